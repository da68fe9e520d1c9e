"""Evaluation of a generation through a ``concurrent.futures``-compatible executor.

The tuner hands each generation (a ``(P, n)`` array of candidates) to
:func:`evaluate`, which splits it into contiguous chunks of candidates,
submits ``problem.evaluate(chunk)`` for each chunk to an executor and
stitches the costs back together in order. Every candidate is simulated
with the same plants, scenarios and noise realisations wherever it runs, and
its runs do not interact with other candidates', so the costs -- and so the
tuned controller -- do not depend on the executor or the number of workers.

Any object with ``submit(fn, *args) -> Future`` works:

- ``None``: evaluate in this process (one batched simulation);
- :func:`process_pool` (``--workers N``): a ``ProcessPoolExecutor``;
- a Dask distributed client's executor, for sweeps larger than one machine::

      from dask.distributed import Client
      client = Client("tcp://scheduler:8786")
      result = FlcTuner(budget="120s").fit(model, executor=client.get_executor())

The problem object is pickled with every chunk, so it must stay small
(parameters, scenarios and seeds, not simulated data).
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing

import numpy as np

from twsbr.errors import ParameterError

__all__ = ["evaluate", "process_pool", "chunk_bounds", "EvaluationProblem"]


class EvaluationProblem:
    """Base class of what an executor evaluates: ``evaluate(X) -> costs``.

    Subclasses hold everything needed to score candidates (picklable) and
    implement :meth:`evaluate`.
    """

    def evaluate(self, X: np.ndarray) -> np.ndarray:
        """Costs of candidates ``X`` (P, n) in the unit box; returns (P,)."""
        raise NotImplementedError


def _run(problem: EvaluationProblem, X: np.ndarray) -> np.ndarray:
    return np.asarray(problem.evaluate(X), dtype=float)


def chunk_bounds(n_items: int, n_chunks: int) -> list[tuple[int, int]]:
    """Contiguous, nearly equal ``(start, stop)`` ranges covering ``range(n_items)``."""
    n_chunks = max(1, min(int(n_chunks), n_items))
    edges = np.linspace(0, n_items, n_chunks + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b > a]


def evaluate(problem: EvaluationProblem, X: np.ndarray, *, executor=None, chunks: int | None = None) -> np.ndarray:
    """Evaluate a generation, possibly in parallel.

    Parameters
    ----------
    problem : EvaluationProblem
    X : ndarray, shape (P, n)
    executor : concurrent.futures.Executor-like, optional
        Anything with ``submit``; ``None`` evaluates here, in one batch.
    chunks : int, optional
        Number of pieces to split the generation into (default: the
        executor's ``_max_workers`` if it has one, else 2).

    Returns
    -------
    ndarray, shape (P,)
    """
    X = np.asarray(X, dtype=float)
    if executor is None or len(X) <= 1:
        return _run(problem, X)
    if chunks is None:
        chunks = getattr(executor, "_max_workers", None) or 2
    futures = [executor.submit(_run, problem, X[a:b]) for a, b in chunk_bounds(len(X), chunks)]
    return np.concatenate([f.result() for f in futures])


def process_pool(workers: int) -> cf.ProcessPoolExecutor:
    """A process pool for ``--workers N``.

    Uses the ``forkserver`` start method where available (``fork`` can
    deadlock with threads in the parent). The simulation is elementwise
    numpy work, single-threaded, so ``N`` workers use ``N`` cores.
    """
    workers = int(workers)
    if workers < 1:
        raise ParameterError(f"--workers must be >= 1, got {workers}")
    methods = multiprocessing.get_all_start_methods()
    ctx = multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")
    return cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
