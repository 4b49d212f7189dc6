"""The PNG writer of every report plot: the figure cut to what it draws, drawn once."""

import io

import matplotlib.pyplot as plt
import numpy as np

from mts_eval.report.plots import DPI, PAD_INCHES, save_figure


def _figure(text_x: float) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(4, 3))
    ax.plot([0, 1], [0, 1], "r-")
    fig.text(text_x, 0.5, "a label", color="b", fontsize=14)
    return fig


def _tight(fig: plt.Figure) -> np.ndarray:
    """What savefig's bbox_inches="tight" writes (drawing the figure twice)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, bbox_inches="tight", pad_inches=PAD_INCHES)
    buf.seek(0)
    return plt.imread(buf)


def test_a_figure_is_cut_to_what_it_draws_as_savefig_tight_cuts_it(tmp_path):
    """Within a pixel of savefig's tight image: the same size, the same content (the
    border that lies beyond the figure's edge in its face colour)."""
    reference = _tight(_figure(0.01))
    save_figure(_figure(0.01), tmp_path / "a.png")
    ours = plt.imread(tmp_path / "a.png")
    assert abs(ours.shape[0] - reference.shape[0]) <= 2
    assert abs(ours.shape[1] - reference.shape[1]) <= 2
    assert (ours[[0, -1]] == 1).all() and (ours[:, [0, -1]] == 1).all()  # white padding
    h, w = min(ours.shape[0], reference.shape[0]) - 2, min(ours.shape[1], reference.shape[1]) - 2
    shifted = [
        np.abs(ours[dy : dy + h, dx : dx + w] - reference[1 : h + 1, 1 : w + 1]).mean()
        for dy in range(3)
        for dx in range(3)
    ]
    assert min(shifted) < 0.01
    blue = (ours[..., 2] > 0.8) & (ours[..., 0] < 0.3)
    assert blue[:, : ours.shape[1] // 8].any()  # the label at the left edge is kept


def test_a_figure_drawing_beyond_its_edge_keeps_all_it_draws(tmp_path):
    """Text placed left of the figure: the image grows to hold it, as savefig's does."""
    save_figure(_figure(-0.4), tmp_path / "b.png")
    ours = plt.imread(tmp_path / "b.png")
    assert ours.shape == _tight(_figure(-0.4)).shape
    assert ours.shape[1] > 4 * DPI  # wider than the figure itself


def test_trial_plots_drawn_on_two_processes_are_those_drawn_on_one(small_dataset, tmp_path):
    """A report's per-trial plots drawn by two worker processes: the same PNGs, byte for
    byte, in the same order on the page."""
    import pandas as pd

    from mts_eval.importers import expand_inputs
    from mts_eval.replay import ReplayConfig, replay_batch
    from mts_eval.report.figures import write_figures

    run = replay_batch(expand_inputs([str(small_dataset)]), None, ReplayConfig(segmenter="logged"))
    steps, trials = pd.DataFrame(run.steps), pd.DataFrame(run.trials)
    pages = {}
    for jobs in (1, 2):
        (tmp_path / str(jobs)).mkdir()
        pages[jobs] = write_figures(tmp_path / str(jobs), trials, steps, "theta", 3, jobs=jobs)
    assert pages[1] == pages[2] and sum(n.startswith("trial_") for n, _ in pages[1]) == 3
    for name, _ in pages[1]:
        assert (tmp_path / "1" / name).read_bytes() == (tmp_path / "2" / name).read_bytes()
