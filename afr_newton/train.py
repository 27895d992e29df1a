"""``python -m afr_newton.train`` = ``afr-newton train``; the entry point for torchrun:

    torchrun --nproc-per-node 8 -m afr_newton.train --num-envs 4096 --terrain all
"""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main(["train", *sys.argv[1:]]))
