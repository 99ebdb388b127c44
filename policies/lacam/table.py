"""The configuration hash table of a LaCAM search (`policies.lacam`): a configuration's 64-bit key and the
open-addressing table (linear probing, a power of two slots) from configurations to their nodes."""

from __future__ import annotations

import numpy as np
from numba import njit

from policies.lacam.state import EMPTY_SLOT, NO_NODE, NODES

_HASH_START = np.uint64(0x9E3779B97F4A7C15)
_HASH_MULT = np.uint64(0x100000001B3)


@njit(cache=True, inline="always")
def _hash(cells):
    h = _HASH_START
    for i in range(cells.shape[0]):
        h = (h ^ np.uint64(cells[i] + 2)) * _HASH_MULT
    h = (h ^ (h >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    h = (h ^ (h >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return h ^ (h >> np.uint64(31))


@njit(cache=True, inline="always")
def _same(config_row, cells):
    for i in range(cells.shape[0]):
        if config_row[i] != cells[i]:
            return False
    return True


@njit(cache=True)
def _find(tree, key, cells):
    """The node holding configuration `cells` (hash `key`), or NO_NODE."""
    table = tree.table
    last = table.shape[0] - 1
    slot = np.int64(key & np.uint64(last))
    while table[slot] != EMPTY_SLOT:
        node = table[slot]
        if tree.key[node] == key and _same(tree.config[node], cells):
            return node
        slot = (slot + 1) & last
    return NO_NODE


@njit(cache=True)
def _insert(table, key, node):
    last = table.shape[0] - 1
    slot = np.int64(key & np.uint64(last))
    while table[slot] != EMPTY_SLOT:
        slot = (slot + 1) & last
    table[slot] = node


@njit(cache=True)
def _refill_table(tree):
    for node in range(tree.counts[NODES]):
        _insert(tree.table, tree.key[node], node)
