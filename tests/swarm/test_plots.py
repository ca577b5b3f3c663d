"""Mission figures: positions along legs, the snapshot's path categories, the PNG and the GIF."""

from __future__ import annotations

import subprocess
import sys
from collections import Counter

import numpy as np
import pytest
from matplotlib.colors import to_hex
from PIL import Image

from scenarios.fields import GaussianMixtureField
from swarm.analysis.plots import (
    SNAPSHOT_PX,
    animate_mission,
    build_snapshot,
    plot_snapshot,
    position_at,
    split_path,
)

BOUNDS = [[0.0, 4.0], [0.0, 4.0]]


def _leg(t0, t1, a, b):
    return (t0, t1, np.array(a, dtype=float), np.array(b, dtype=float))


# Robot 0 has finished two legs by t = 5 and is a quarter into its third; robot 1 is
# half-way along its second leg; robot 2 started late (t = 1) and stopped at t = 3.
LEGS = {
    0: [_leg(0, 2, (0, 0), (2, 0)), _leg(2, 4, (2, 0), (2, 2)), _leg(4, 8, (2, 2), (0, 2))],
    1: [_leg(0, 4, (0, 0), (0, 4)), _leg(4, 6, (0, 4), (2, 4))],
    2: [_leg(1, 3, (1, 1), (3, 1))],
}
T = 5.0


@pytest.fixture(scope="module")
def field():
    peaks = [((3.0, 3.0), 1.0, 0.8), ((1.0, 2.5), 0.6, 0.6)]
    return GaussianMixtureField(peaks, BOUNDS).grid(40, 30)


@pytest.fixture(scope="module")
def knowledge(field):
    # A blurred guess of the field and an uncertainty growing away from the origin.
    mean = 0.8 * field.values + 0.05 * field.X / 4.0
    std = 0.05 + 0.1 * np.hypot(field.X, field.Y) / 4.0
    return mean, std


def _snapshot(field, knowledge, **kw):
    mean, std = knowledge
    args = dict(
        field=field, knowledge_mean=mean, knowledge_std=std, legs=LEGS, t=T,
        source=(3.0, 3.0), focus_robot=0,
    )  # fmt: skip
    return build_snapshot(**(args | kw))


def _lines_by_gid(fig):
    ax_k = fig.axes[1]
    return {ln.get_gid(): ln for ln in ax_k.get_lines() if ln.get_gid()}


# -- position_at ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("robot", "t", "expected"),
    [
        (0, -1.0, (0, 0)),  # before the first leg: its start
        (0, 0.0, (0, 0)),
        (0, 1.0, (1, 0)),  # midpoint of leg 0
        (0, 2.0, (2, 0)),  # leg end = next leg start
        (0, 3.0, (2, 1)),
        (0, 4.0, (2, 2)),
        (0, 6.0, (1, 2)),
        (0, 8.0, (0, 2)),
        (0, 100.0, (0, 2)),  # held after the last leg
        (1, 5.0, (1, 4)),
        (2, 0.0, (1, 1)),  # before a late first leg
        (2, 2.0, (2, 1)),
        (2, 9.0, (3, 1)),
    ],
)
def test_position_at_interpolates_and_holds(robot, t, expected):
    np.testing.assert_allclose(position_at(LEGS[robot], t), expected, atol=1e-12)


def test_position_at_holds_in_a_gap_between_legs():
    legs = [_leg(0, 1, (0, 0), (1, 0)), _leg(3, 4, (1, 0), (1, 1))]
    np.testing.assert_allclose(position_at(legs, 2.0), (1, 0))
    np.testing.assert_allclose(position_at(legs, 3.5), (1, 0.5))


def test_position_at_accepts_plain_lists_and_zero_length_legs():
    legs = [(0.0, 0.0, [0.0, 0.0], [0.0, 0.0]), (0.0, 2.0, [0.0, 0.0], [2.0, 2.0])]
    np.testing.assert_allclose(position_at(legs, 1.0), (1, 1))


def test_position_at_rejects_no_legs():
    with pytest.raises(ValueError, match="at least one leg"):
        position_at([], 1.0)


# -- the path categories ----------------------------------------------------------------------


def test_split_path_default_shares_every_finished_leg():
    shared, unshared, planned = split_path(LEGS[0], T)
    np.testing.assert_allclose(shared, [(0, 0), (2, 0), (2, 2)])
    np.testing.assert_allclose(unshared[0], (2, 2))
    np.testing.assert_allclose(unshared[-1], (1.5, 2))
    np.testing.assert_allclose(planned, [(1.5, 2), (0, 2)])


def test_split_path_legs_after_the_last_broadcast_are_not_shared():
    shared, unshared, planned = split_path(LEGS[0], T, shared_until=2.0)
    np.testing.assert_allclose(shared, [(0, 0), (2, 0)])
    np.testing.assert_allclose(unshared[0], (2, 0))
    np.testing.assert_allclose(unshared[-1], (1.5, 2))
    assert any(np.allclose(p, (2, 2)) for p in unshared)
    np.testing.assert_allclose(planned, [(1.5, 2), (0, 2)])


def test_split_path_finished_robot_has_nothing_planned():
    shared, unshared, planned = split_path(LEGS[2], T)
    np.testing.assert_allclose(shared, [(1, 1), (3, 1)])
    assert unshared.shape == (0, 2) and planned.shape == (0, 2)


def test_split_path_at_a_decision_shows_the_whole_plan():
    shared, unshared, planned = split_path(LEGS[0], 4.0)
    np.testing.assert_allclose(shared, [(0, 0), (2, 0), (2, 2)])
    assert unshared.shape == (0, 2)
    np.testing.assert_allclose(planned, [(2, 2), (0, 2)])


# -- the snapshot -----------------------------------------------------------------------------


STYLE = {"shared": "-", "unshared": ":", "planned": "--"}


@pytest.mark.parametrize("shared_until", [None, {0: 2.0}])
def test_snapshot_draws_each_path_category(field, knowledge, shared_until):
    fig = _snapshot(field, knowledge, shared_until=shared_until)
    lines = _lines_by_gid(fig)
    kinds = Counter(gid.split(":")[0] for gid in lines)
    # Robots 0 and 1 are mid-leg (all three categories), robot 2 has finished (shared only).
    assert kinds == {"shared": 3, "unshared": 2, "planned": 2, "robot": 3, "source": 1}
    assert {g for g in lines if g.startswith("planned")} == {"planned:0", "planned:1"}
    for gid, line in lines.items():
        kind, _, robot = gid.partition(":")
        if kind in STYLE:
            # One colour per robot (its C<i>), the path category by line style.
            assert line.get_linestyle() == STYLE[kind], gid
            assert to_hex(line.get_color()) == to_hex(f"C{robot}"), gid
    n_shared = len(lines["shared:0"].get_xdata())
    assert n_shared == (2 if shared_until else 3)


def test_snapshot_panels_map_contours_and_legend(field, knowledge):
    fig = _snapshot(field, knowledge, epsilon_m=0.2)
    ax_u, ax_k = fig.axes[:2]
    assert len(ax_u.get_images()) == 1  # the σ(x) map
    assert len(fig.axes) == 3  # and its colorbar
    styles = [c.get_linestyle()[0][1] is not None for c in ax_k.collections]
    assert sorted(styles) == [False, True]  # the true field solid, the knowledge dashed
    assert ax_k.get_xlim() == (0.0, 4.0) and ax_k.get_ylim() == (0.0, 4.0)
    assert ax_k.get_xlabel() == "x (m)" and ax_k.get_ylabel() == "y (m)"
    labels = {t.get_text() for t in fig.legends[0].get_texts()}
    assert {"travelled, shared", "travelled, not shared", "planned", "true field"} <= labels
    assert len(ax_k.patches) == 1  # the epsilon circle


def test_snapshot_sigma_scale_is_fixed_when_given(field, knowledge):
    mean, std = knowledge
    limits = []
    for scale in (1.0, 0.02):  # two snapshots of one run: their σ maps differ 50-fold
        fig = _snapshot(field, (mean, scale * std), std_limit=0.4)
        (im,) = fig.axes[0].get_images()
        limits.append(im.get_clim())
        assert "0–0.4: fixed" in fig.axes[2].get_ylabel()
    assert limits == [(0.0, 0.4), (0.0, 0.4)]
    # Without a limit the scale is the map's own range, and the colour bar says so.
    fig = _snapshot(field, knowledge)
    assert fig.axes[0].get_images()[0].get_clim() == (0.0, pytest.approx(std.max()))
    assert "this map's range" in fig.axes[2].get_ylabel()


def test_robot_labels_stay_inside_the_panels_and_off_the_titles(field, knowledge):
    # Robots at the top edge and in the top-right corner: their labels must not climb into
    # the panel titles above.
    legs = {
        0: [_leg(0, 4, (0.5, 0.5), (2.0, 3.98))],
        1: [_leg(0, 4, (0.5, 0.5), (3.99, 3.99))],
        2: [_leg(0, 4, (0.5, 0.5), (1.0, 1.0))],
    }
    fig = _snapshot(field, knowledge, legs=legs, t=4.0, title="case · policy · seed 0")
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    for ax in fig.axes[:2]:
        title = ax.title.get_window_extent(renderer)
        box = ax.get_window_extent(renderer)
        labels = [t for t in ax.texts if str(t.get_gid()).startswith("label:")]
        assert len(labels) == 3
        for text in labels:
            bb = text.get_window_extent(renderer)
            assert not bb.overlaps(title), text.get_text()
            assert box.x0 <= bb.x0 and bb.x1 <= box.x1 and box.y0 <= bb.y0 and bb.y1 <= box.y1


def test_snapshot_rejects_mismatched_knowledge(field, knowledge):
    mean, std = knowledge
    with pytest.raises(ValueError, match=r"knowledge_mean .* must match"):
        _snapshot(field, (mean, std[:-1]))


def test_plot_snapshot_writes_png_of_the_expected_size(field, knowledge, tmp_path):
    mean, std = knowledge
    out = plot_snapshot(
        tmp_path / "sub" / "snap.png", field=field, knowledge_mean=mean, knowledge_std=std,
        legs=LEGS, t=T, source=(3.0, 3.0), focus_robot=1, title="synthetic",
    )  # fmt: skip
    assert out.exists()
    with Image.open(out) as im:
        assert im.format == "PNG"
        assert im.size == SNAPSHOT_PX


# -- the animation ----------------------------------------------------------------------------


def test_animate_mission_writes_gif_with_one_frame_each(field, tmp_path):
    out = animate_mission(
        tmp_path / "anim.gif", field=field, legs=LEGS, t_end=8.0, source=(3.0, 3.0), frames=12,
        fps=5,
    )  # fmt: skip
    with Image.open(out) as im:
        assert im.format == "GIF"
        assert im.n_frames == 12
        assert im.info["duration"] == 200
        w, h = im.size
        assert w > 300 and h > 300


def test_animate_mission_has_a_legend_and_a_knowledge_panel(field, knowledge, tmp_path):
    _mean, std = knowledge
    out = animate_mission(
        tmp_path / "anim.gif", field=field, legs=LEGS, t_end=8.0, source=(3.0, 3.0), frames=8,
        fps=4, knowledge=[(2.0, std), (6.0, 0.5 * std)], focus_robot=0, std_limit=0.3,
        title="synthetic · random-walk · seed 0 · 3 robots",
    )  # fmt: skip
    with Image.open(out) as im:
        assert im.n_frames == 8
        w, h = im.size
        assert w > 1.5 * h  # two panels side by side, the legend at the right
        im.seek(0)
        first = np.asarray(im.convert("RGB"))
        im.seek(7)
        last = np.asarray(im.convert("RGB"))
    right = slice(w // 2, int(0.8 * w))
    # Before the first map the σ panel is empty; from t = 2 s on it shows one.
    assert (first[:, right] != last[:, right]).any()


def test_animate_mission_frames_share_one_palette_so_still_parts_keep_their_colour(
    field, knowledge, tmp_path
):
    _mean, std = knowledge
    maps = [(t, (1.0 - t / 8.0) * std) for t in np.linspace(0.0, 8.0, 14)]  # > 10 snapshots
    out = animate_mission(
        tmp_path / "anim.gif", field=field, legs=LEGS, t_end=8.0, source=(3.0, 3.0), frames=16,
        fps=4, knowledge=maps, focus_robot=0,
    )  # fmt: skip
    frames = []
    with Image.open(out) as im:
        for k in range(im.n_frames):
            im.seek(k)
            frames.append(np.asarray(im.convert("RGB")).astype(int))
    # One palette for all frames: what stays still in the picture keeps its colour exactly
    # from frame to frame (the legend, at the right; with a median cut per frame 28,275 of its
    # pixels changed), and the palette still holds the σ maps' colours.
    w = frames[0].shape[1]
    legend = [f[:, int(0.88 * w) :] for f in frames]
    assert all((part == legend[0]).all() for part in legend[1:])
    colours = [len(np.unique(f.reshape(-1, 3) @ [65536, 256, 1])) for f in frames]  # RGB as one int
    assert min(colours) > 20  # and it holds the maps' colours (not a few flat ones)


def test_animate_mission_rejects_no_frames(field, tmp_path):
    with pytest.raises(ValueError, match="frames and fps must be >= 1"):
        animate_mission(tmp_path / "x.gif", field=field, legs=LEGS, t_end=1.0, source=(0, 0),
                        frames=0)  # fmt: skip


def test_import_leaves_pyplot_and_the_backend_alone():
    # Read the raw rcParams entry: matplotlib.get_backend() would itself import pyplot.
    code = (
        "import sys, matplotlib; raw = lambda: dict.__getitem__(matplotlib.rcParams, 'backend'); "
        "b = raw(); import swarm.analysis.plots; "
        "print('matplotlib.pyplot' in sys.modules, raw() == b)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "True"]


def test_mission_titles_name_the_policy_alpha_seed_and_swarm_size():
    from scenarios import load_scenario
    from swarm.mission.outputs import mission_title

    case2 = load_scenario("case2")
    assert mission_title(case2.with_overrides(seed=3)) == (
        "case2 · bayes-swarm α=auto · seed 3 · 5 robots"
    )
    fixed = case2.with_overrides(seed=3, alpha=0.4)
    assert mission_title(fixed) == "case2 · bayes-swarm α=0.4 · seed 3 · 5 robots"
    walk = case2.with_overrides(policy="random-walk", robots=4)
    assert mission_title(walk) == "case2 · random-walk · seed 0 · 4 robots"  # no α to show
