"""The run folder every training script writes: CSV and TensorBoard logs, numbered checkpoints (with the Adam
state beside the net) and finding the latest one to resume from, and the Ctrl-C report (exit status 130).

torch is imported inside the functions that need it, so that `--help` and the flag checks stay fast.
"""

from __future__ import annotations

import csv
import re
import shlex
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import torch
    from torch.utils.tensorboard import SummaryWriter

    from policies.local_net import LocalNet
    from policies.network import PolicyValueNet

EXIT_INTERRUPTED = 130  # the shell's status for a process stopped by Ctrl-C (SIGINT)
OPTIMIZER_FILE = "optimizer.pt"  # the Adam state beside a checkpoint, for resuming
LOG_FILE = "log.csv"


class NonFiniteLoss(ArithmeticError):
    """The training loss became nan or inf (a bad hyperparameter or diverging weights): stop, keep what was saved."""


def command_line() -> str:
    """This process's command line, as the checkpoints' metadata records it."""
    return shlex.join([sys.executable] + sys.argv)


def tensorboard_dir(out: Path, logdir: str | None) -> Path:
    """--logdir, or OUT/tb."""
    return Path(logdir) if logdir else out / "tb"


def tensorboard_writer(out: Path, logdir: str | None) -> SummaryWriter:
    """A TensorBoard writer into `tensorboard_dir(out, logdir)`."""
    from torch.utils.tensorboard import SummaryWriter

    return SummaryWriter(log_dir=str(tensorboard_dir(out, logdir)))


class CsvLog:
    """A CSV file with fixed columns, one flushed row per `write`: new with its header, or appended to when
    `append` (a resumed run) and the file exists. With `keep_upto` the rows whose first column is a number
    above it are dropped first: the rows a killed run wrote for epochs its checkpoints do not hold, which the
    resumed run writes again."""

    def __init__(self, path: Path, columns: Sequence[str], append: bool, keep_upto: int | None = None) -> None:
        new = not (append and path.is_file())
        if not new and keep_upto is not None:
            _drop_rows_after(path, keep_upto)
        self.file = open(path, "w" if new else "a", newline="")
        self.writer = csv.DictWriter(self.file, list(columns), extrasaction="ignore")
        if new:
            self.writer.writeheader()
            self.file.flush()

    def write(self, row: Mapping[str, Any]) -> None:
        """One row; missing columns stay blank."""
        self.writer.writerow({k: row.get(k, "") for k in self.writer.fieldnames})
        self.file.flush()

    def close(self) -> None:
        self.file.close()

    def __enter__(self) -> CsvLog:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, value: BaseException | None, traceback: TracebackType | None
    ) -> None:
        self.close()


def _drop_rows_after(path: Path, last: int) -> None:
    with open(path, newline="") as file:
        rows = list(csv.reader(file))
    keep = rows[:1] + [r for r in rows[1:] if not (r and r[0].isdigit() and int(r[0]) > last)]
    if len(keep) != len(rows):
        with open(path, "w", newline="") as file:
            csv.writer(file).writerows(keep)


def numbered_dirs(out: Path, pattern: re.Pattern[str], needs: Iterable[str] = ()) -> list[tuple[int, Path]]:
    """The folders of `out` whose name matches `pattern` (its group 1: the number) and that hold every file
    in `needs`, as (number, path), ascending."""
    needed = tuple(needs)
    found = [
        (int(m.group(1)), path)
        for path in out.glob("*")
        if (m := pattern.match(path.name)) and path.is_dir() and all((path / name).is_file() for name in needed)
    ]
    return sorted(found)


def latest_checkpoint(out: Path, pattern: re.Pattern[str], needs: Iterable[str] = ()) -> tuple[Path, int] | None:
    """(path, number) of the highest-numbered checkpoint folder in `out` (see `numbered_dirs`), or None."""
    found = numbered_dirs(out, pattern, needs)
    if not found:
        return None
    number, path = found[-1]
    return path, number


def latest_loadable(
    out: Path, pattern: re.Pattern[str], load: Callable[[Path], Any], needs: Iterable[str] = ()
) -> tuple[Path, int, Any] | None:
    """(path, number, load(path)) of the newest checkpoint folder that loads, or None; each newer folder that
    does not (empty, or corrupt: `load` raises a ValueError) is passed over with a warning on stderr."""
    for number, path in reversed(numbered_dirs(out, pattern)):
        missing = [name for name in needs if not (path / name).is_file()]
        try:
            if missing:
                raise ValueError(f"missing {', '.join(missing)}")
            return path, number, load(path)
        except ValueError as exc:
            print(f"warning: passing over {path}: {exc}", file=sys.stderr)
    return None


def save_with_optimizer(
    path: Path, net: PolicyValueNet, optimizer: torch.optim.Optimizer, extra_meta: dict[str, Any]
) -> Path:
    """`policies.save_checkpoint` of `net` at `path`, with the optimizer's state beside it (OPTIMIZER_FILE)."""
    import torch

    from policies.network import save_checkpoint, write_atomically

    saved = save_checkpoint(path, net, extra_meta=extra_meta)
    state = optimizer.state_dict()
    write_atomically(saved / OPTIMIZER_FILE, lambda tmp: torch.save(state, tmp))
    return saved


def adam(net: PolicyValueNet | LocalNet, lr: float, checkpoint: Path | None = None) -> torch.optim.Adam:
    """Adam over `net`'s parameters, with the state saved beside `checkpoint` when there is one (resume)."""
    import torch

    from policies.network import CheckpointError, load_tensors, tensor_bytes_limit

    optimizer = torch.optim.Adam(net.parameters(), lr=lr)
    if checkpoint is not None and (checkpoint / OPTIMIZER_FILE).is_file():
        # Adam keeps two numbers per parameter: the file is bounded by three times the net before it is read
        file = checkpoint / OPTIMIZER_FILE
        state = load_tensors(file, tensor_bytes_limit(3 * net.num_parameters()), str(file))
        try:
            optimizer.load_state_dict(state)
        except Exception as exc:  # torch raises many types for a corrupt or foreign file
            raise CheckpointError(
                f"{checkpoint / OPTIMIZER_FILE} is not this net's optimizer state ({type(exc).__name__})"
            ) from None
    return optimizer


def set_torch_threads(threads: int) -> None:
    """torch's CPU threads for training (at least one)."""
    import torch

    torch.set_num_threads(max(1, threads))


def progress(iterable: Iterable[Any] | None = None, **options: Any) -> Any:
    """A tqdm progress bar (`tqdm(iterable, **options)`): the one place the training scripts import tqdm."""
    from tqdm import tqdm  # no stubs installed

    return tqdm(iterable, **options)


def interrupted(message: str) -> int:
    """Report a Ctrl-C on stderr; the exit status for it."""
    print(message, file=sys.stderr)
    return EXIT_INTERRUPTED
