"""Train a stair-traversal policy (``dbee.tasks.train``: ``python scripts/train.py --help`` lists the flags).

python scripts/train.py --algo ppo --device cuda --worlds 4096 --iterations 1500 --out runs/ppo_hybrid
python scripts/train.py --resume --out runs/ppo_hybrid --time-budget 540   # continue in a 10-minute call
torchrun --nproc_per_node=4 scripts/train.py --device cuda --worlds 4096 --out runs/ppo_4gpu  # 4 x 4096 worlds
"""

from __future__ import annotations

import sys

import warp as wp
from dbee.tasks.train import main, parse

if __name__ == "__main__":
    wp.config.log_level = wp.LOG_WARNING
    sys.exit(main(parse()))
