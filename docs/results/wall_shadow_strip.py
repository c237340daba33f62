"""The shared clip's masks with the faint wall-shadow rule off (top row,
`weak_shadow_ratio = 0`) and on (bottom row, the default 0.85), cropped round the person:
    python docs/results/wall_shadow_strip.py OUT.png 80 140 200 260 320
(docs/figures/wall_shadow_real.jpg is that strip at 0.75 scale; primed from every third
frame, as it was drawn)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mask_strip import strip

strip(sys.argv[1], "weak_shadow_ratio", (0.0, 0.85), [int(a) for a in sys.argv[2:]], prime_every=3)
