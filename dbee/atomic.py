"""Files written atomically: through a temporary file beside the target and ``os.replace``, so a reader (a
resumed run, an evaluation of a kept policy, a report) never sees a half-written file, even when the writer is
killed mid-write (a GPU call's time limit, a machine taken back).

One place for it: checkpoints, TorchScript policies, ONNX exports and JSON reports all go through
:func:`replaced_atomically`. Standard library only, so the deployment runtime can use it without torch.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def replaced_atomically(path: str | Path) -> Iterator[Path]:
    """Yields a temporary path beside ``path`` (same folder, same suffix: ``name.tmp.pt`` for ``name.pt``) to
    write; on leaving without an error it replaces ``path``; on an error it is removed and ``path`` is untouched."""
    path = Path(path)
    tmp = path.with_name(f"{path.stem}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def default_file_mode() -> int:
    """The mode a new file gets from ``open()`` under this process's umask (0o644 under the usual 0o022).
    ``tempfile.mkstemp`` creates its files 0o600 whatever the umask: a writer built on it sets this mode, so
    its output reads like every other."""
    umask = os.umask(0)  # reading the umask means setting it: put it straight back
    os.umask(umask)
    return 0o666 & ~umask


def write_text_atomic(path: str | Path, text: str) -> None:
    """``text`` written to ``path`` atomically."""
    with replaced_atomically(path) as tmp:
        tmp.write_text(text)


def copy_atomic(source: str | Path, path: str | Path) -> None:
    """A copy of the file ``source`` at ``path``, written atomically."""
    with replaced_atomically(path) as tmp:
        shutil.copyfile(source, tmp)


def torch_save_atomic(obj: object, path: str | Path) -> None:
    """``torch.save(obj)`` at ``path`` (a checkpoint), written atomically."""
    import torch

    with replaced_atomically(path) as tmp:
        torch.save(obj, tmp)


def save_torchscript_atomic(module, path: str | Path) -> None:
    """A TorchScript module (``torch.jit.ScriptModule``) saved at ``path``, written atomically."""
    with replaced_atomically(path) as tmp:
        module.save(str(tmp))
