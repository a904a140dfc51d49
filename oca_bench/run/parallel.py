"""An experiment's cell groups in worker processes (``trainer.processes`` > 1).

:meth:`oca_bench.run.evaluation.Evaluator.groups` splits the cells into groups of one chain each
(X+Ref and X+Zero-OCA share one evaluation pass); :func:`run_groups` hands them, seeds
interleaved so that the first groups train different chains, to ``processes`` spawned
processes with ``threads`` torch threads each. Every worker builds the experiment from the same
resolved config and invocation (overrides, swept keys: the run names and keys come out the
same), trains through the shared stage cache (its file locks make a worker that needs a stage
another is training wait for it, then reuse it) and logs its train and eval runs under the
parent run in the same MLflow store. What changes with ``processes``: the wall time, and the
torch thread count stages train with (recorded as each train run's ``env/torch_threads``;
stage keys do not hold it, evaluation keys hold the weights' SHA-256), nothing else.

Groups start one at a time as workers free up (:func:`pick`): a group whose chain holds a stage
that a running group's chain is still to train waits while any other can start, so that no
worker sits on another's stage lock while work is left that needs no lock (the order decides
which process trains what, never a key or a number).

``run_groups(experiment, cfg, invocation, groups, parent, processes, threads, needs, done) ->
(results, counts)`` (``experiment``: the class each worker builds, ``Experiment``; ``needs``:
per group, the stage keys of its chain; ``done(key)``: whether that stage's checkpoint is
there):
``results`` as :meth:`Evaluator.run_cells` (cell name -> run_cell's dict), ``counts`` the
workers' stage bookkeeping merged ("trained", "reused", "quarantined", "missing",
"across_code", "eval_across_code"). Interrupted (Ctrl-C, SIGTERM), the workers get SIGTERM and
end their open runs KILLED before the interruption goes on.
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import multiprocessing as mp
import os
import signal

log = logging.getLogger(__name__)
COUNTS = ("trained", "reused", "quarantined", "missing", "across_code")
_WORKER: dict = {}  # this worker process's experiment, runner, evaluation cache, parent


def _start(experiment: type, cfg: dict, invocation: dict, parent: str, threads: int) -> None:
    """A worker's initializer: ``threads`` torch threads, the ``experiment`` class
    (:class:`oca_bench.run.experiment.Experiment`) built from ``cfg`` and ``invocation``."""
    os.environ["OMP_NUM_THREADS"] = str(threads)
    import torch
    from omegaconf import OmegaConf

    from oca_bench.run.eval_cache import EvalCache
    from oca_bench.tracking.console import quiet_libraries

    quiet_libraries()  # as the parent process: no per-Trainer boilerplate from the workers
    torch.set_num_threads(threads)
    exp = experiment(OmegaConf.create(cfg), invocation=invocation)
    _WORKER.update(
        exp=exp,
        runner=exp.make_runner(parent),
        evals=EvalCache(exp.cache_dir / "evals"),
        parent=parent,
    )


def _run(names: list[str]) -> tuple[dict, dict]:
    """One group (cell names) in this worker: its results and the stages it trained/reused."""
    from oca_bench.util.interrupts import sigterm_interrupts

    exp, runner = _WORKER["exp"], _WORKER["runner"]
    cells = {exp.plan.cell_name(c): c for c in exp.cells}
    before = {k: len(getattr(runner, k)) for k in COUNTS}
    ev_before = len(exp.evaluator.across_code)
    with sigterm_interrupts():
        results = exp.evaluator.run_group(
            [cells[n] for n in names], _WORKER["parent"], runner, _WORKER["evals"]
        )
    counts = {k: list(getattr(runner, k)[before[k] :]) for k in COUNTS}
    counts["eval_across_code"] = list(exp.evaluator.across_code[ev_before:])
    return results, counts


def interleave(groups: list[list], seed_of) -> list[list]:
    """``groups`` reordered round-robin over their seeds (``seed_of(group)``), each seed's in
    its order: the first groups train different seeds' chains instead of waiting on one."""
    by_seed: dict = {}
    for g in groups:
        by_seed.setdefault(seed_of(g), []).append(g)
    queues, out = list(by_seed.values()), []
    while any(queues):
        for q in queues:
            if q:
                out.append(q.pop(0))
    return out


def pick(pending: list[int], needs: list[list[str]], running: list[int], done) -> int:
    """The group of ``pending`` (indices into ``needs``, in their order) to start next: the
    first whose chain holds no stage that is not ``done`` and is in the chain of a ``running``
    group (which trains it, or waits for it); where every pending group holds one, the first
    (it waits on that stage's lock, then reuses it)."""
    busy = {k for i in running for k in needs[i] if not done(k)}
    for i in pending:
        if busy.isdisjoint(needs[i]):
            return i
    return pending[0]


def run_groups(
    experiment: type,
    cfg: dict,
    invocation: dict,
    groups: list[list[str]],
    parent: str,
    processes: int,
    threads: int,
    needs: list[list[str]],
    done,
) -> tuple[dict, dict]:
    from tqdm.auto import tqdm

    results: dict[str, dict] = {}
    counts: dict[str, list] = {k: [] for k in (*COUNTS, "eval_across_code")}
    ctx = mp.get_context("spawn")  # a fresh interpreter: no inherited store connections
    pool = cf.ProcessPoolExecutor(
        max_workers=processes,
        mp_context=ctx,
        initializer=_start,
        initargs=(experiment, cfg, invocation, parent, threads),
    )
    pending, running = list(range(len(groups))), {}

    def start() -> None:
        while pending and len(running) < processes:
            i = pick(pending, needs, list(running.values()), done)
            pending.remove(i)
            running[pool.submit(_run, groups[i])] = i

    bar = tqdm(total=sum(len(g) for g in groups), desc="cells", unit="cell", disable=None)
    try:
        start()
        while running:
            finished, _ = cf.wait(running, return_when=cf.FIRST_COMPLETED)
            for fut in finished:
                del running[fut]
                res, c = fut.result()
                results.update(res)
                for k, v in c.items():
                    counts[k].extend(v)
                bar.update(len(res))
            start()
    except BaseException:
        for p in list((getattr(pool, "_processes", None) or {}).values()):
            if p.is_alive():
                os.kill(p.pid, signal.SIGTERM)
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    finally:
        bar.close()
    pool.shutdown(wait=True)
    order = [n for g in groups for n in g]
    return {n: results[n] for n in order}, counts


__all__ = ["interleave", "pick", "run_groups"]
