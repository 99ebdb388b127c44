"""Whether a run will compile its heaviest kernels (numba's first use), so the command line can say so.

numba compiles each kernel on its first call and keeps the machine code in its on-disk cache: a fresh install
spends most of its first evaluation compiling (the search kernel alone takes tens of seconds on 2 cores), later
runs load the code in a fraction of a second. A run that is about to compile says so instead of sitting silent.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Iterable

# (module, kernel) of the longest compilation each family of algorithms needs, by algorithm name prefix.
HEAVY_KERNELS = {
    "search": ("hybrid.mcts.kernels", "run_agent_iterations"),  # every MAMCTS preset (the agents tree)
    "lacam": ("policies.lacam.search", "_search"),  # lacam, lacam_lns, classic_* presets
}


def _families(name: str) -> set[str]:
    """The heavy-kernel families algorithm `name` (a registry name, overrides allowed) compiles."""
    from hybrid.mcts.config import PRESETS

    base = name.split(":", 1)[0]
    families = {"search"} if base in PRESETS else set()
    if base.startswith(("lacam", "classic")):  # LaCAM's plan: lacam, lacam_lns and the anchored presets
        families.add("lacam")
    return families


def is_cached(module: str, kernel: str) -> bool:
    """Whether numba's cache holds code for `module.kernel` (any signature); True when that cannot be told."""
    try:
        dispatcher = getattr(importlib.import_module(module), kernel)
        index = dispatcher._cache._cache_file._index_path  # numba's cache locator (an internal, hence the guard)
    except (ImportError, AttributeError):
        return True
    return os.path.exists(index)


def to_compile(algorithms: Iterable[str]) -> list[str]:
    """The algorithms among `algorithms` whose heaviest kernel is not in numba's cache yet."""
    families = {name: _families(name) for name in algorithms}
    cold = {f for f in set().union(*families.values()) if not is_cached(*HEAVY_KERNELS[f])} if families else set()
    return [name for name, needs in families.items() if needs & cold]


def compile_notice(algorithms: Iterable[str]) -> str | None:
    """One line telling the user a first run compiles, or None when everything heavy is cached."""
    cold = to_compile(algorithms)
    if not cold:
        return None
    return (
        f"note: first use of {', '.join(cold)}: compiling their kernels (numba) takes up to a minute or two on 2 "
        "cores, once; later runs load them from the cache in about a second"
    )
