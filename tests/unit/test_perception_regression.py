"""Perception regression on fixed generated homes (issue #19): per-class recall and precision
of the image side of perception (detect + shape + size + locate) must not fall below the
floors below.

Homes: generated seeds REGRESSION_SEEDS, with the appearance catalogue (green, brown, clear
and blue bottles, standing or lying; plates and bowls of six colours; embers, small fires
and blazes; clutter; the rug, lampshade, sweater and flame poster). From each object, views
at 1.2 m and 2.2 m with a clear line of sight (tests/support/views.py), three frames each.
These seeds are tuning seeds (evaluation/tuning_seeds.py): benchmarks/hazards.py refuses
them, and a test below checks that.

The floors are what the detector reached when this test was written, minus a margin (they
are guards against a change quietly breaking a class, not targets; the issue's targets are
scored by benchmarks/hazards.py on unseen homes).
"""

from __future__ import annotations

import os

import pytest

from tests.support import require

pytest.importorskip("mujoco")
engine = pytest.importorskip("services.sim.engine")

from evaluation.tuning_seeds import TUNING_SEEDS  # noqa: E402
from services.sim.config import SimConfig  # noqa: E402
from services.sim.generator import generate  # noqa: E402
from tests.support.views import score_views  # noqa: E402

os.environ.setdefault("MUJOCO_GL", "egl")
REGRESSION_SEEDS = (1, 2, 3)
# Per class: (recall floor, precision floor), over the views of all REGRESSION_SEEDS.
# Measured when written (2026-12-20, final commit of issue #19's branch): fire 3/6 views
# found, 3/3 correct; bottle 6/11, 21/33; plate 8/12, 13/17 (per view and frame, so far
# below what tracking over many frames reaches). Fire precision 1.0: no view of a rug,
# lampshade, sweater, poster or cushion may give a located fire.
# Remeasured (motion-compensated flicker, gate 9, hue gate): fire 6/6 views
# found, 8/8 correct (main then: 3/6, 3/3); bottle 6/11, 21/27; plate 8/12, 13/14 (the same on
# main): the fire recall floor rises to 0.8.
FLOORS = {"fire": (0.8, 1.0), "bottle": (0.45, 0.55), "plate": (0.55, 0.65)}


def test_regression_seeds_are_tuning_seeds():
    assert set(REGRESSION_SEEDS) <= TUNING_SEEDS


@pytest.fixture(scope="module")
def stats():
    total: dict[str, dict[str, int]] = {}
    for seed in REGRESSION_SEEDS:
        sc = generate(seed)
        try:
            sim = engine.Simulation(sc, ["nao1"], SimConfig(), 0)
        except Exception as exc:  # noqa: BLE001 - any render failure is "cannot render"
            require(False, f"cannot render: {exc}")
        try:
            for cls, st in score_views(sc, sim).items():
                for k, n in st.items():
                    total.setdefault(cls, {}).setdefault(k, 0)
                    total[cls][k] += n
        finally:
            sim.close()
    return total


@pytest.mark.parametrize("cls", sorted(FLOORS))
def test_per_class_recall_and_precision_floors(stats, cls):
    st = stats[cls]
    recall = st["found"] / st["truth"]
    precision = st["correct"] / st["reported"] if st["reported"] else 1.0
    floor_r, floor_p = FLOORS[cls]
    assert st["truth"] >= 4, st  # the homes do hold enough views of the class
    assert recall >= floor_r, (cls, st, recall)
    assert precision >= floor_p, (cls, st, precision)
