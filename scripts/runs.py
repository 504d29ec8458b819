"""Tools that read finished runs, one subcommand each (the logic lives in ``dbee.runs``):

    python scripts/runs.py pick-checkpoint runs/ppo_hybrid          # the kept policy with the best training success
    python scripts/runs.py eval-checkpoints BASE.pt RUN ... --out runs/eval_ckpt   # every kept policy, paired
    python scripts/runs.py select-validated runs/val/stair7 runs/val/pyramid1   # a pick on validation sweeps
    python scripts/runs.py paired-change runs/eval/start runs/eval/refined     # paired change of energy
    python scripts/runs.py reward-terms runs/ppo_hybrid --last 50   # weighted reward terms per control step
    python scripts/runs.py log-windows runs/refine --every 50       # per-window means of a training log
    python scripts/runs.py inspect-policy runs/ppo_hybrid/policy.pt # its observation normaliser per term
    python scripts/runs.py plot-ablation --runs RUN ... --out docs/ablation.png   # the actuation ablation's figure

``python scripts/runs.py SUBCOMMAND --help`` gives each one's arguments.
"""

from __future__ import annotations

import importlib
import sys

from dbee.runs import TOOLS


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in TOOLS:
        print(__doc__.strip())
        if argv and argv[0] not in ("-h", "--help"):
            print(
                f"\nruns.py: error: unknown subcommand {argv[0]!r}; choose one of {', '.join(TOOLS)}", file=sys.stderr
            )
            return 2
        return 0 if argv else 2
    tool = importlib.import_module(f"dbee.runs.{TOOLS[argv[0]]}")
    return tool.main(tool.parse(argv[1:]))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
