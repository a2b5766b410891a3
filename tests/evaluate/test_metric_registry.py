"""The metric registry is the one list: the summary, history, gate, CLI and schema agree with it."""
import numpy as np

from harness.evaluate import metric_registry, metrics
from harness.pipeline import history, report


def test_every_registered_metric_is_computed_and_known_everywhere():
    rng = np.random.default_rng(0)
    ref = rng.random((24, 24, 3)) + 0.5
    c = metrics.compare(ref * 1.05, ref)
    summary = c.summary()
    for name in metric_registry.METRICS:
        assert name in summary, name
    assert history.METRICS == metric_registry.tracked()
    assert all(history.HIGHER_IS_WORSE[m] == metric_registry.higher_is_worse(m) for m in history.METRICS)
    props = report.report_schema()["properties"]["records"]["items"]["properties"]
    assert all(m in props for m in metric_registry.METRICS)
    from harness.cli import main

    hist = main.commands["history"]
    choices = [p for p in hist.params if p.name == "metric"][0].type.choices
    assert tuple(choices) == metric_registry.tracked() + ("all",)
    # the parameters each metric used travel with the comparison
    assert {"ssim", "flip", "pointwise"} <= set(c.params)
