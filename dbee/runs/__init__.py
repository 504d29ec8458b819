"""Tools that read finished runs: training runs (``log.jsonl``, ``checkpoints/``) and evaluations
(``summary.json``). One module per tool, each with ``parse(argv)`` and ``main(args)``; ``scripts/runs.py`` names
them as subcommands (``python scripts/runs.py pick-checkpoint runs/ppo_hybrid``)."""

from __future__ import annotations

# subcommand -> module of dbee.runs
TOOLS = {
    "pick-checkpoint": "pick_checkpoint",
    "eval-checkpoints": "eval_checkpoints",
    "select-validated": "select_validated",
    "paired-change": "paired_change",
    "reward-terms": "reward_terms",
    "log-windows": "log_windows",
    "inspect-policy": "inspect_policy",
    "plot-ablation": "plot_ablation",
}


def prog(module: str) -> str:
    """The name a tool's messages and usage give: ``runs.py <subcommand>``."""
    name = module.rsplit(".", 1)[-1]
    return "runs.py " + next(k for k, v in TOOLS.items() if v == name)
