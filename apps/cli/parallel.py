"""Independent in-process flights at once, one per core (`blimp scenario --paths`, the push sweep, the
scenario report, the tests' flights)."""

from __future__ import annotations

import multiprocessing
import os
from typing import Callable


def call(function: Callable, *args):
    """function(*args): in_parallel's worker when the calls are of different functions."""
    return function(*args)


def in_parallel(function: Callable, calls: list[tuple], workers: int | None = None) -> list:
    """[function(*call) for call in calls], the calls at once in worker processes, one per core: flights
    are independent and each takes one core (the graph is one thread). The workers are fresh
    interpreters (spawn: a fork would copy the Zenoh threads a caller may run); `function` and what it
    returns must pickle (a module-level function, samples, rows, dataclasses)."""
    workers = min(len(calls), workers or os.cpu_count() or 1)
    if workers <= 1:
        return [function(*call) for call in calls]
    with multiprocessing.get_context("spawn").Pool(workers) as pool:
        return pool.starmap(function, calls)
