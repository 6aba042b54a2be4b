from dettools.cli import main

main()
