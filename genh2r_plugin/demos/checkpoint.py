"""Crash safety for a dataset being written: roll it back to its last finalized state.

LeRobot appends episodes through open parquet writers that only become readable files at
``finalize()``; a process killed before that leaves files without a footer and metadata that counts
episodes it never finished. Every finalize is therefore followed by a checkpoint in the sidecar: the list
of the dataset's files with their sizes and a copy of the few metadata files LeRobot rewrites in place
(``info.json``, ``stats.json``, ``tasks.parquet``). Finalized data and episode files are never rewritten
(LeRobot starts new files on resume), so on restart ``recover`` deletes whatever appeared since the
checkpoint, restores the rewritten files, and the generator redoes the episodes that were lost.
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

log = logging.getLogger("genh2r.checkpoint")

REWRITTEN = ("meta/info.json", "meta/stats.json", "meta/tasks.parquet")
OWN_FILES = ("README.md", "meta/genh2r_episodes.json")  # written by us after the last checkpoint


def _files(root: Path) -> dict[str, int]:
    if not root.exists():
        return {}
    return {str(p.relative_to(root)): p.stat().st_size for p in root.rglob("*") if p.is_file()}


def write_checkpoint(root: Path, sidecar: Path, previous: dict | None) -> dict:
    """Snapshot the finalized dataset at ``root``; returns the checkpoint record for the state file.

    The copies go to a new numbered folder; the caller writes the record into its state (atomically) and
    only then calls ``drop_stale`` — a crash at any point leaves one complete checkpoint to return to.
    """
    n = (previous or {}).get("n", 0) + 1
    folder = sidecar / f"checkpoint-{n}"
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    for rel in REWRITTEN:
        if (root / rel).exists():
            shutil.copy2(root / rel, folder / Path(rel).name)
    files = {k: v for k, v in _files(root).items() if k not in OWN_FILES}
    return {"n": n, "files": files}


def drop_stale(sidecar: Path, keep: int) -> None:
    for folder in sidecar.glob("checkpoint-*"):
        if folder.name != f"checkpoint-{keep}":
            shutil.rmtree(folder, ignore_errors=True)


def recover(root: Path, sidecar: Path, checkpoint: dict | None) -> bool:
    """Bring ``root`` back to ``checkpoint`` (or remove it when nothing was ever checkpointed).

    Returns whether anything had to be undone. Raises if a finalized file was damaged, naming it.
    """
    current = {k: v for k, v in _files(root).items() if k not in OWN_FILES}
    if checkpoint is None:
        if current:
            log.warning(
                "%s: no finalized state to keep (interrupted before the first checkpoint); removing it", root
            )
            shutil.rmtree(root)
            return True
        return False
    expected = checkpoint["files"]
    if current == expected:
        drop_stale(sidecar, checkpoint["n"])
        return False
    extra = sorted(set(current) - set(expected))
    for rel in extra:
        (root / rel).unlink()
    folder = sidecar / f"checkpoint-{checkpoint['n']}"
    for rel in REWRITTEN:
        if rel in expected:
            shutil.copy2(folder / Path(rel).name, root / rel)
    for rel, size in expected.items():
        path = root / rel
        if not path.exists() or path.stat().st_size != size:
            raise RuntimeError(
                f"{path}: finalized dataset file changed since checkpoint {checkpoint['n']} "
                f"(size {path.stat().st_size if path.exists() else 'missing'}, expected {size}); "
                "it cannot be recovered automatically"
            )
    drop_stale(sidecar, checkpoint["n"])
    log.warning(
        "%s: rolled back to checkpoint %d (removed %d unfinished files)", root, checkpoint["n"], len(extra)
    )
    return True
