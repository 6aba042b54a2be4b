"""The DET paper's three experiments, end to end over many logs: record (or take the given clean
logs) -> inject -> detect -> track -> repair with every method -> replay on the robot (Robot
follows the diffusion angle, GT-Robot the IMU) -> report, with figures like its Fig. 3.

    cfg = ExperimentConfig(names=("durations",), per_cell=5, jobs=2)
    run(cfg, "reports/durations")   # logs under reports/durations/logs, then report.md & co.

The parts: planning.py (the experiments' cells, the job per log, the anomaly's interval),
paper.py (the paper's reference numbers and the table that sets ours beside them), running.py
(every pass on every log, then the reports). docs/experiments.md describes a run and its report.
"""

from dettools.experiment.paper import PAPER, paper_comparison
from dettools.experiment.planning import DURATIONS, EXPERIMENTS, SEED_OFFSET, ExperimentConfig, check_source, interval, plan
from dettools.experiment.running import params, run, run_job, write_report

__all__ = ["DURATIONS", "EXPERIMENTS", "PAPER", "SEED_OFFSET", "ExperimentConfig", "check_source", "interval", "paper_comparison", "params",
           "plan", "run", "run_job", "write_report"]
