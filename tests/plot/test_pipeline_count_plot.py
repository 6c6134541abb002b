"""The pipeline target-count figure draws from a study without simulating one."""

import numpy as np

from dishsurf.design.pipeline_count import PipelineCountStudy
from dishsurf.plot.pipeline_count import plot_pipeline_count


def _study(rule):
    counts = (20, 80, 320)
    err = np.array([[0.2e-3, 0.3e-3], [0.02e-3, 0.025e-3], [0.013e-3, 0.013e-3]])
    err[0, 1] = np.nan  # a failed run leaves a gap in the band, not an error
    flags = np.zeros((3, 2), dtype=bool)
    return PipelineCountStudy(
        telescope="qtt",
        counts=counts,
        rule=rule,
        draws=1,
        trials=2,
        exposures=4,
        elevation_deg=20.0,
        seed=0,
        error_m=err,
        error_inside_m=0.9 * err,
        error_outside_m=1.5 * err,
        sigma_rms_m=2 * err,
        sigma_median_m=err,
        n_readings=np.full((3, 2), 100),
        n_cameras=np.full((3, 2), 50),
        degenerate=flags,
        failed=np.isnan(err),
        messages=(),
        truth_rms_m=np.array([0.3e-3]),
        reading_sigma_rms_m=0.0125e-3,
        n_inside=1888,
        n_outside=160,
    )


def test_plot_writes_a_png(tmp_path):
    path = tmp_path / "count.png"
    fig = plot_pipeline_count(path, [_study("rings"), _study("lines")])
    assert path.read_bytes()[:4] == b"\x89PNG"
    assert fig.axes[0].get_xscale() == "log"  # the figure comes back to the caller
