"""A run's record: the small files its tables are made of (stage markers, metrics, expert episode lists),
which ``--publish`` copies into ``docs/results_record/<scale>/`` and ``--resume-from`` continues from."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

from ..constants import METRICS_FILE

RECORD_DIR = "results_record"  # under --publish: what a run on another machine resumes from
EXPERT_STAGES = ("demos_", "expert_")  # the stage markers of what the experts made (demonstrations, rows)


def expert_versions(out: Path) -> dict[Path, int]:
    """The experts' version recorded in each of ``out``'s expert stage markers (1: before versions)."""
    markers = sorted((out / "stages").glob("*.json"))
    return {
        m: json.loads(m.read_text()).get("expert_version", 1)
        for m in markers
        if m.name.startswith(EXPERT_STAGES)
    }


def _record_files(root: Path) -> list[Path]:
    """What the tables are made of, relative to ``root``: stage markers, evaluation metrics, expert
    episodes (small JSON files; no datasets, checkpoints or videos)."""
    patterns = (
        "stages/*.json",
        f"eval/*/{METRICS_FILE}",
        "expert_eval/*/meta/genh2r_episodes.json",
        "imitation/*.json",
    )
    return sorted(f.relative_to(root) for pattern in patterns for f in root.glob(pattern))


def copy_record(src: Path, dest: Path, overwrite: bool = True) -> int:
    copied = 0
    for rel in _record_files(src):
        if overwrite or not (dest / rel).exists():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src / rel, dest / rel)
            copied += 1
    return copied


def resume_from_record(record: Path, out: Path) -> int:
    """Seed ``out`` with a published record (``--publish`` writes one), so that a run on another machine
    continues: the recorded evaluations are kept, and only what the missing ones need is run again
    (demonstrations and checkpoints are regenerated on demand; scenes and seeds are deterministic)."""
    if not (record / "stages").is_dir():
        raise FileNotFoundError(f"{record} is not a reproduce record (no stages/ folder)")
    return copy_record(record, out, overwrite=False)


# Before ablations were named records, their runs were named by their place in the list; a record or a run
# folder of that time keeps its results under these names (a frozen history: never derived from ABLATIONS)
LEGACY_RUN_NAMES = {
    "ablation0": "genh2r_no_flow",
    "ablation1": "genh2r_no_prediction",
    "ablation2": "genh2r_no_flow_no_prediction",
    "ablation3": "genh2r_frame_stacking",
    "ablation4": "genh2r_no_endpoints",
    "ablation5": "genh2r_no_dart",
}
_LEGACY = re.compile(r"(?<![A-Za-z0-9])(" + "|".join(LEGACY_RUN_NAMES) + r")(?=_s\d)")
RUN_FOLDERS = ("stages", "eval", "imitation", "train", "logs")  # where a run's name names files


def _new_name(text: str) -> str:
    return _LEGACY.sub(lambda m: LEGACY_RUN_NAMES[m.group(1)], text)


def rename_legacy_runs(root: Path) -> int:
    """Rename the index-named ablation runs of ``root`` (a run folder or a record) to their keys: the files
    and folders named by a run, and the run's name inside its stage markers (in their paths). Returns how
    many were renamed; a run already under its new name is left as it is."""
    renamed = 0
    for folder in RUN_FOLDERS:
        for path in sorted((root / folder).glob("*")) if (root / folder).is_dir() else []:
            new = path.with_name(_new_name(path.name))
            if new == path or new.exists():
                continue
            if folder == "stages" and path.suffix == ".json":
                path.write_text(_new_name(path.read_text()))
            path.rename(new)
            renamed += 1
    return renamed
