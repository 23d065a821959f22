"""Cells that differ only in hyperparameter values, trained as ONE vmapped program, each still an ordinary run
directory: the program is `tqc_jax.training.programs.HParamTrainer` (G cells x K seeds), and each cell is trained
by its own `tqc_jax.run.training_run.TrainingRun` (its logs, checkpoints, summaries and exported policies, the
same files as the cell trained alone with K vmapped seeds, resumable alone too) on a `CellView` of the program.

The runs move in lockstep: every cell's run is a thread whose view meets the others at a barrier on each call of
the program (`chunk`, `evaluate`, `compile`); the last to arrive runs the group program on the cells' carries
joined (`programs.concat_runs`) and hands each its part (`programs.split_runs`). Every cell has the same schedule
(chunks, evaluations, checkpoints), so the calls pair up; a stop (the grid's time budget) is decided once per
step for all of them, after every cell's hooks of that chunk (`SharedDecision`). An error in one cell's thread breaks the barrier for the others; the first
real error is raised in the caller.
"""

from __future__ import annotations

import copy
import threading
from typing import Any, Callable, Dict, List, Optional, Sequence

import jax

from tqc_jax.training.programs import HParamTrainer, Program, concat_runs, split_runs


class Lockstep:
    """The meeting point of G cells' calls of one `HParamTrainer` (cell g: its runs g K .. g K + K - 1)."""

    def __init__(self, group: HParamTrainer):
        self.group = group
        self.sizes = [group.num_seeds] * group.num_settings
        self.calls: List[Any] = [None] * len(self.sizes)
        self.results: List[Any] = [None] * len(self.sizes)
        self.barrier = threading.Barrier(len(self.sizes), action=self.run)
        self.others: List[threading.Barrier] = []  # other meeting points of the same cells (`SharedDecision`)

    def call(self, g: int, op: str, carry, arg=None):
        """Cell g's call `op` ("chunk", "evaluate" or "compile") with its carry; returns its part of the result."""
        self.calls[g] = (op, carry, arg)
        self.barrier.wait()
        return self.results[g]

    def run(self) -> None:
        """The group's call, with every cell's carry (run by the last thread to arrive at the barrier)."""
        ops = {(op, arg) for op, _, arg in self.calls}
        if len(ops) != 1:
            raise RuntimeError(f"the cells of one program called it differently: {sorted(map(str, ops))}")
        (op, arg), carries = ops.pop(), [c for _, c, _ in self.calls]
        self.calls = [None] * len(self.sizes)
        if op == "compile":  # shapes only: nothing is copied
            self.group = self.group.compile(jax.eval_shape(concat_runs, carries))
            self.results = [self.group.compile_times] * len(self.sizes)
            return
        steps = {self.group.env_steps(c) for c in carries}
        if len(steps) != 1:
            raise RuntimeError(f"the cells of one program are at different env steps {sorted(steps)}")
        method = self.group.chunk if op == "chunk" else self.group.evaluate
        carry, out = method(concat_runs(carries), arg)
        parts, bounds = split_runs(carry, self.sizes), [sum(self.sizes[:g]) for g in range(len(self.sizes) + 1)]
        if op == "chunk":  # device metrics with a leading run axis
            outs = [jax.tree_util.tree_map(lambda x, a=a, b=b: x[a:b], out) for a, b in zip(bounds, bounds[1:])]
        else:  # one dict per run
            outs = [out[a:b] for a, b in zip(bounds, bounds[1:])]
        self.results = list(zip(parts, outs))


class CellView(Program):
    """Cell g of a `Lockstep`: a K-seed program as `TrainingRun` sees it (the cell's own loop: its config and its
    agent, for the files it writes; the keys and carry of its K seeds), whose calls go to the group's program."""

    batched = True

    def __init__(self, lockstep: Lockstep, g: int, loop):
        self.lockstep, self.g, self.loop = lockstep, g, loop
        group = lockstep.group
        self.seeds = group.seeds[g * group.num_seeds:(g + 1) * group.num_seeds]
        self._init = group._init

    def chunk(self, carry, eval_step: Optional[int] = None):
        return self.lockstep.call(self.g, "chunk", carry, eval_step)

    def evaluate(self, carry, step: int):
        return self.lockstep.call(self.g, "evaluate", carry, step)

    def compile(self, carry) -> "CellView":
        compiled = copy.copy(self)
        compiled.compile_times = dict(self.lockstep.call(self.g, "compile", carry))
        return compiled

    def check_fits(self) -> None:
        self.lockstep.group.check_fits()  # the whole group's buffers, on this device

    def describe(self) -> str:
        return f"cell {self.g} of {self.lockstep.group.describe()}"


class SharedDecision:
    """`decide(step)`, called by every cell of a `Lockstep` after each chunk: the cells wait for each other, then
    `rule(step)` is evaluated once (after every cell's bookkeeping of that chunk, e.g. its log lines) and all get
    its answer, so that the cells of one program stop after the same chunk."""

    def __init__(self, lockstep: Lockstep, rule: Callable[[int], bool]):
        self.rule, self.steps, self.answer = rule, set(), False
        self.barrier = threading.Barrier(len(lockstep.sizes), action=self.evaluate)
        lockstep.others.append(self.barrier)  # broken with the lockstep's on an error

    def evaluate(self) -> None:
        if len(self.steps) != 1:
            raise RuntimeError(f"the cells of one program asked about different steps {sorted(self.steps)}")
        self.answer = bool(self.rule(self.steps.pop()))

    def __call__(self, step: int) -> bool:
        self.steps.add(step)
        self.barrier.wait()
        return self.answer


def run_in_lockstep(lockstep: Lockstep, jobs: Sequence[Callable[[], Any]]) -> List[Any]:
    """Runs job g (cell g's training run, calling its `CellView`) in thread g; returns their results in order. An
    error in one breaks the barrier for the others; the first error that is not that consequence is raised."""
    results: List[Any] = [None] * len(jobs)
    errors: Dict[int, BaseException] = {}

    def work(g: int) -> None:
        try:
            results[g] = jobs[g]()
        except BaseException as e:  # noqa: BLE001 - handed to the caller below
            errors[g] = e
            for barrier in [lockstep.barrier] + lockstep.others:
                barrier.abort()

    threads = [threading.Thread(target=work, args=(g,), name=f"cell-{g}") for g in range(len(jobs))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if errors:
        real = [e for e in errors.values() if not isinstance(e, threading.BrokenBarrierError)]
        raise (real or list(errors.values()))[0]
    return results


__all__ = ["Lockstep", "CellView", "SharedDecision", "run_in_lockstep"]
