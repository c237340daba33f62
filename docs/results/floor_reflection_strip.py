"""The shared clip's masks with the floor-reflection rule off (top row,
`shadow_reflection_margin = 0`) and on (bottom row, 0.15), cropped round the person;
MediaPipe's foot landmarks (MP.npz, key "image", optional) as cyan dots:
    python docs/results/floor_reflection_strip.py OUT.png [MP.npz] 80 140 200 260"""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mask_strip import strip

args = sys.argv[2:]
lm = np.load(args.pop(0))["image"] if args[0].endswith(".npz") else None
strip(sys.argv[1], "shadow_reflection_margin", (0.0, 0.15), [int(a) for a in args], lm)
