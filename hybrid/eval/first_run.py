"""Whether a run will compile its heaviest kernels (numba's first use), so the command line can say so.

numba compiles each kernel on its first call and keeps the machine code in its on-disk cache: a fresh install
spends most of its first evaluation compiling (the search kernel alone takes ten seconds or more on 2 cores),
later runs load the code in a fraction of a second. A run that is about to compile says so instead of sitting
silent.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterable
from typing import Any

# A heavy kernel: (module, name, variant): the dispatcher `module.name`, or `module.name[variant]` for the search
# kernels compiled in two variants (without and with the learned policies: hybrid.mcts.kernels' `_variants`).
Kernel = tuple[str, str, int | None]
LACAM: Kernel = ("policies.lacam.search", "_search", None)  # lacam, lacam_lns, classic_* presets


def _search_kernel(config: Any) -> Kernel:
    """The kernel a search of `config` (a hybrid.SearchConfig) spends its first run compiling: the iteration
    loop of its tree kind, or with a Python evaluator the walk it calls between evaluations."""
    from hybrid.mcts.rollouts import LEARNED_POLICIES

    evaluators = config.prior_fn is not None or config.value_fn is not None
    module, name = "hybrid.mcts.kernels", "AGENT_ITERATIONS"
    if config.tree == "joint":
        name = "SELECT_LEAF" if evaluators else "JOINT_ITERATIONS"
    elif evaluators:
        module, name = "hybrid.mcts.batches", "AGENTS_COLLECT"
    learned = config.rollout_policy in LEARNED_POLICIES or config.fill_policy in LEARNED_POLICIES
    return (module, name, int(learned))


def _kernels(name: str) -> set[Kernel]:
    """The heavy kernels algorithm `name` (a registry name, overrides allowed) compiles."""
    from hybrid.errors import ConfigError
    from hybrid.eval.agents import AlgorithmError, parse_spec
    from hybrid.mcts.config import PRESETS

    base = name.split(":", 1)[0]
    kernels: set[Kernel] = set()
    if base in PRESETS:
        config = PRESETS[base]
        try:  # an override may change the tree or the policies; a bad one fails later, in its own words
            config = config.replace(**{k: v for k, v in parse_spec(name).overrides.items() if hasattr(config, k)})
        except (AlgorithmError, ConfigError, TypeError, ValueError):
            pass
        kernels.add(_search_kernel(config))
    if base.startswith(("lacam", "classic")):  # LaCAM's plan: lacam, lacam_lns and the anchored presets
        kernels.add(LACAM)
    return kernels


def is_cached(kernel: Kernel) -> bool:
    """Whether numba's cache holds code for `kernel` (any signature, this variant, the current source); True when
    that cannot be told."""
    module, name, variant = kernel
    try:
        dispatcher = getattr(importlib.import_module(module), name)
        if variant is not None:
            dispatcher = dispatcher[variant]
        cache = dispatcher._cache  # numba's cache (an internal, hence the guard)
        ours = cache._index_key(None, dispatcher.targetctx.codegen())[1:]  # (machine, hashes of code and closure)
        index = cache._cache_file._load_index()  # {} when missing or stale (the source changed)
    except (ImportError, AttributeError, TypeError, IndexError):
        return True
    return any(key[1:] == ours for key in index)


def to_compile(algorithms: Iterable[str]) -> list[str]:
    """The algorithms among `algorithms` whose heaviest kernel is not in numba's cache yet."""
    needs = {name: _kernels(name) for name in algorithms}
    cold = {kernel for kernel in set().union(*needs.values()) if not is_cached(kernel)} if needs else set()
    return [name for name, kernels in needs.items() if kernels & cold]


def compile_notice(algorithms: Iterable[str]) -> str | None:
    """One line telling the user a first run compiles, or None when everything heavy is cached."""
    cold = to_compile(algorithms)
    if not cold:
        return None
    return (
        f"note: first use of {', '.join(cold)}: compiling their kernels (numba) takes up to a minute on 2 "
        "cores, once; later runs load them from the cache in about a second"
    )
