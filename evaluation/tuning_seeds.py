"""The generated-home seeds that tuning or a test has looked at: never scored as results.

Every seed named here was used to choose a threshold (docs, probes of issue #19) or is
pinned by a test (tests/unit/test_perception_generated.py, test_perception_obstacles.py,
test_sim_generator.py, test_perception_regression.py). ``benchmarks/hazards.py`` refuses to
score them; a test checks that the seeds the perception tests use are listed here.
"""

from __future__ import annotations

# 1-4: the perception tests' homes and the issue #19 probes (catalogue detector tuning);
# 11, 12: whole-system runs of issue #19 whose false reports were read (12 was scored unseen
# at commit 57848c1 first, then its false misalignment reports set the placement rule).
TUNING_SEEDS: frozenset[int] = frozenset({1, 2, 3, 4, 11, 12})


def refused(seeds: list[int]) -> list[int]:
    """The seeds of ``seeds`` that must not be scored."""
    return sorted(s for s in seeds if s in TUNING_SEEDS)
