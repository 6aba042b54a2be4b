"""dettools.registry names each list once; the stages that implement the names agree with it."""

from __future__ import annotations

from dettools import registry


def test_every_name_is_listed_once():
    for name in ("METHODS", "KINDS", "PRESETS", "SPEEDS", "CONTROLLERS", "PRIORS", "DECODES", "EXPERIMENTS", "TRAIN_MODES", "EVIDENCE"):
        names = getattr(registry, name)
        assert len(set(names)) == len(names), f"{name} repeats a name: {names}"
    assert registry.METHODS == registry.ANGLE_METHODS + registry.VIDEO_METHODS + registry.LEARNED_ANGLE_METHODS


def test_the_stages_implement_exactly_the_registry_names():
    from dettools.detect import PRESETS
    from dettools.record.operator import SPEEDS
    from dettools.repair.series.baselines import METHODS
    from dettools.replay.controllers import CLASSICAL

    assert tuple(METHODS) == registry.ANGLE_METHODS  # an angle baseline per name, in order
    assert tuple(PRESETS) == registry.PRESETS
    assert tuple(SPEEDS) == registry.RECORD_SPEEDS  # the paper's four, then the human operator
    assert ("policy", *CLASSICAL) == registry.CONTROLLERS


def test_every_kind_injects_and_every_method_has_a_topic(sim_log, tmp_path):
    from dettools import inject, topics
    from dettools.log.reader import LogReader

    for k, kind in enumerate(registry.KINDS):
        out = tmp_path / f"{kind}.mcap"
        iv = inject.run(sim_log, out, inject.InjectConfig(kind=kind, start_frame=40, end_frame=50, seed=k))
        assert iv.kind == kind
        with LogReader(out) as r:
            assert [i.kind for i in r.intervals(topics.TRUTH_ANOMALY)] == [kind]
    assert len({topics.angle(m) for m in registry.METHODS}) == len(registry.METHODS)
