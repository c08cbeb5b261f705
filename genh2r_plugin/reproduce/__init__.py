"""genh2r-reproduce: scenes -> demonstrations -> training -> evaluation, stage by stage, resumable.

- ``plan``: the scales, the named ablations and the runs each scale trains and evaluates;
- ``commands``: the ``lerobot-train`` / ``lerobot-eval`` commands and what of them decides a result;
- ``stages``: the stage runner and ``run``, a whole scale;
- ``report``: the tables and pictures rebuilt from the stages' results;
- ``record``: what ``--publish`` keeps and ``--resume-from`` continues from;
- ``cli``: the command.
"""

from .cli import main
from .commands import lerobot_eval_args, lerobot_train_args
from .plan import ABLATIONS, SCALES, SCALES_DIR, Ablation, Run, Scale, load_scale, load_scales, plan_runs
from .record import resume_from_record
from .report import collect, write_results
from .stages import Pipeline, run

__all__ = [
    "ABLATIONS",
    "SCALES",
    "SCALES_DIR",
    "Ablation",
    "Pipeline",
    "Run",
    "Scale",
    "collect",
    "lerobot_eval_args",
    "lerobot_train_args",
    "load_scale",
    "load_scales",
    "main",
    "plan_runs",
    "resume_from_record",
    "run",
    "write_results",
]
