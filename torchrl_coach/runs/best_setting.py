"""Figure 5.3's settings: each method's best (e, K) from the cells of Figures 5.1 and 5.2.

Section 4.1.1 of the thesis: "once the previous experiments are done, we choose the best
combination of parameters e and K for each method, and then the experiments are repeated with
those same values but with observations formed by absolute positions". One (e, K) per method,
then, not per task, chosen among the five combinations that Figures 5.1 (e = 0.01, 0.1, 1 at
K = 15000) and 5.2 (K = 3000, 15000, 30000 at e = 0.1) trained with relative observations.

The thesis does not write how "best" was scored; its figures plot success against time steps,
so here a cell's score is each seed's mean success over all its evaluations (the area under
its curve), averaged over the seeds and then over the three tasks, each task weighing the
same. The combination with the highest score is chosen; a tie (the same successes, up to the
float rounding of their sums) goes to the one with fewer corrections at the end. While some cells are missing, candidates are compared pairwise
on the tasks both have (a candidate ranks by how many others it beats there), since a mean over
fewer tasks is not comparable with one over more: leaving out the hardest task would otherwise
lift a candidate above one that beats it everywhere they meet. With every cell there this is the
plain ranking by score. How far the choice stands above the others is given as a
difference with a 95 % bootstrap interval (each task's seeds of each cell resampled on their
own), so a choice within the seeds' spread is seen as one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import torch

from torchrl_coach.runs.results import Group, SeedCurve, published_seed_curves

TASKS = ("plate-slide", "drawer-open", "button-press-topdown")
METHODS = ("bd_coach", "d_coach")
#: (e, K) of Figure 5.1's cells, then of Figure 5.2's; (0.1, 15000) is in both.
FIG5_1 = ((0.01, 15000), (0.1, 15000), (1.0, 15000))
FIG5_2 = ((0.1, 3000), (0.1, 15000), (0.1, 30000))
CANDIDATES = tuple(dict.fromkeys(FIG5_1 + FIG5_2))
#: Scores closer than this are a tie. A score is a mean of success rates, multiples of one
#: evaluation episode in (episodes x evaluations x seeds x tasks), about 1e-4 in chapter 5, so
#: two cells that differ at all differ by far more; summing the same rates in another order
#: differs by a few ulps (1e-16 each), far less.
SCORE_TIE = 1e-9


@dataclass
class Candidate:
    """One method's (e, K) and, per task, each seed's mean success and final corrections."""

    method: str
    error_magnitude: float
    buffer_size: int
    success: dict[str, list[float]] = field(default_factory=dict)
    corrections: dict[str, list[float]] = field(default_factory=dict)

    @property
    def missing(self) -> list[str]:
        return [task for task in TASKS if task not in self.success]

    @property
    def score(self) -> float:
        """The mean over the tasks present of the mean over their seeds (nan with none)."""
        return self.on(list(self.success))[0] if self.success else math.nan

    @property
    def final_corrections(self) -> float:
        return self.on(list(self.success))[1] if self.success else math.nan

    def on(self, tasks: list[str]) -> tuple[float, float]:
        """The score and the final corrections over ``tasks`` alone (all of them present)."""
        success = [sum(self.success[t]) / len(self.success[t]) for t in tasks]
        corrections = [sum(self.corrections[t]) / len(self.corrections[t]) for t in tasks]
        return sum(success) / len(tasks), sum(corrections) / len(tasks)

    def beats(self, other: Candidate) -> bool:
        """Higher score on the tasks both have (a tie: fewer corrections there); with no task
        in common, on the tasks each has."""
        tasks = [t for t in TASKS if t in self.success and t in other.success]
        mine, theirs = (
            (c.on(tasks) for c in (self, other))
            if tasks
            else ((c.score, c.final_corrections) for c in (self, other))
        )
        ahead = mine[0] - theirs[0]
        return ahead > SCORE_TIE or (abs(ahead) <= SCORE_TIE and mine[1] < theirs[1])


@dataclass
class Choice:
    """A method's choice: the candidates best first, and whether every cell was there."""

    method: str
    ranked: list[Candidate]

    @property
    def best(self) -> Candidate:
        return self.ranked[0]

    @property
    def complete(self) -> bool:
        return all(not c.missing for c in self.ranked) and len(self.ranked) == len(CANDIDATES)


def _setting(condition: str, name: str) -> str | None:
    for part in condition.split(", "):
        key, sep, value = part.partition("=")
        if sep and key == name:
            return value
    return None


def read_cells(
    roots: list[Path], observation: str = "relative", oracle: str = "raw"
) -> dict[Group, list[SeedCurve]]:
    """The published cells under ``roots`` of the thesis' teacher and ``observation``.

    A cell published under two figures (e = 0.1, K = 15000 is in 5.1 and 5.2) is read once:
    the first root holding it wins, so its seeds are not counted twice.
    """
    cells: dict[Group, list[SeedCurve]] = {}
    for root in roots:
        for group, seeds in published_seed_curves([root]).items():
            parts = group.condition.split(", ")
            # the thesis' teacher only: a noisy or a re-rated teacher names itself in the condition
            if parts[2:] == [observation, f"{oracle} oracle"] and group not in cells:
                cells[group] = seeds
    return cells


def choose(cells: dict[Group, list[SeedCurve]], methods: tuple[str, ...] = METHODS) -> list[Choice]:
    """Each method's candidates ranked by :attr:`Candidate.score`, best first.

    A candidate with no cell at all ranks last. One missing some tasks is scored on the tasks
    it has and ranked by how many of the other candidates it :meth:`~Candidate.beats` on the
    tasks they share (the :class:`Choice` is then not :attr:`~Choice.complete`); with every
    cell there, that is the ranking by score, a tie going to fewer corrections.
    """
    choices = []
    for method in methods:
        candidates = {(e, k): Candidate(method, e, k) for e, k in CANDIDATES}
        for group, seeds in cells.items():
            e, k = _setting(group.condition, "e"), _setting(group.condition, "K")
            if group.method != method or e is None or k is None:
                continue
            candidate = candidates.get((float(e), int(k)))
            if candidate is None or group.task not in TASKS:
                continue  # not a cell of Figures 5.1 / 5.2
            candidate.success[group.task] = [sum(p[2] for p in c) / len(c) for c in seeds]
            candidate.corrections[group.task] = [c[-1][1] for c in seeds]
        scored = [c for c in candidates.values() if not math.isnan(c.score)]
        wins = {id(c): sum(c.beats(o) for o in scored if o is not c) for c in scored}
        ranked = sorted(
            candidates.values(),
            key=lambda c: (
                math.isnan(c.score),
                -wins.get(id(c), 0),
                -c.score if not math.isnan(c.score) else 0.0,
                c.final_corrections,
            ),
        )
        choices.append(Choice(method, ranked))
    return choices


def score_difference(
    a: Candidate, b: Candidate, resamples: int, generator: torch.Generator
) -> tuple[float, float, float] | None:
    """``a.score - b.score`` over the tasks both have, with its 95 % bootstrap interval.

    Each task's seeds of each candidate are resampled on their own (independent trainings);
    each resample averages over the tasks as :attr:`Candidate.score` does. None when the two
    share no task.
    """
    tasks = [t for t in TASKS if t in a.success and t in b.success]
    if not tasks:
        return None
    point, draws = 0.0, torch.zeros(resamples, dtype=torch.float64)
    for task in tasks:
        for sign, values in ((1.0, a.success[task]), (-1.0, b.success[task])):
            x = torch.tensor(values, dtype=torch.float64)
            index = torch.randint(0, x.numel(), (resamples, x.numel()), generator=generator)
            draws += sign * x[index].mean(-1) / len(tasks)
            point += sign * float(x.mean()) / len(tasks)
    low, high = torch.quantile(draws, torch.tensor([0.025, 0.975], dtype=torch.float64))
    return point, float(low), float(high)


def overrides(choices: list[Choice]) -> list[str]:
    """The ``recipes/train.py`` overrides that run Figure 5.3 with these choices.

    A method without any cell gets none (``configs/experiment/fig5_3.yaml``'s value stands).
    """
    return [
        item
        for c in choices
        if not math.isnan(c.best.score)
        for item in (
            f"best.{c.method}.error_magnitude={c.best.error_magnitude}",
            f"best.{c.method}.buffer_size={c.best.buffer_size}",
        )
    ]
