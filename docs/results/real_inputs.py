"""The shared real clip as other cameras and phones deliver it (issue 10: footage this
project did not make): re-encoded at other sizes, as 10-bit HEVC (a phone's HDR default),
and stored turned with a display rotation (a phone's portrait video: the sensor's
landscape frames plus a matrix that turns them), each run through `mocapcam run video`
and scored against MediaPipe's world landmarks of the original (mediapipe_compare.py).

    PYTHONPATH=. python docs/results/real_inputs.py MP.npz [--seeds 0 1] [--keep DIR]

MP.npz: `mediapipe_compare.py landmarks` of ../shared/data/video/walk-side-wall.mp4. The
variants are made with the FFmpeg binary of imageio-ffmpeg (a test dependency); frames
stay aligned with the original, so MediaPipe's landmarks score every variant. Prints per
variant and seed the run's summary line (frames tracked), then mediapipe_compare's
table (frames < 190: she walks forwards; from 190 she walks backwards, a known failure).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
CLIP = HERE.parents[2] / "shared" / "data" / "video" / "walk-side-wall.mp4"
SPLIT = 190

#: name -> FFmpeg arguments (output options, then "+rot" = remux with a display rotation)
VARIANTS: dict[str, list[str]] = {
    "original": [],
    "320x180": ["-vf", "scale=320:180", "-c:v", "libx264", "-crf", "20"],
    "480x270": ["-vf", "scale=480:270", "-c:v", "libx264", "-crf", "20"],
    "1920x1080": ["-vf", "scale=1920:1080", "-c:v", "libx264", "-crf", "20"],
    "hevc-10bit": [
        "-c:v",
        "libx265",
        "-pix_fmt",
        "yuv420p10le",
        "-crf",
        "24",
        "-preset",
        "ultrafast",
        "-tag:v",
        "hvc1",
    ],
    "turned-90 (portrait phone)": ["-vf", "transpose=1", "-c:v", "libx264", "-crf", "20", "+rot"],
}


def make(ffmpeg: str, name: str, args: list[str], folder: Path) -> Path:
    if not args:
        return CLIP
    out = folder / f"{name.split()[0]}.mp4"
    rot = "+rot" in args
    enc = [a for a in args if a != "+rot"]
    first = out.with_suffix(".stored.mp4") if rot else out
    base = [ffmpeg, "-y", "-loglevel", "error"]
    subprocess.run([*base, "-i", str(CLIP), *enc, "-pix_fmt", "yuv420p", str(first)]
                   if "-pix_fmt" not in enc else [*base, "-i", str(CLIP), *enc, str(first)],
                   check=True)  # fmt: skip
    if rot:  # transpose=1 turns the frames clockwise; +90 (counterclockwise) turns them back
        subprocess.run([*base, "-display_rotation", "90", "-i", str(first), "-c", "copy",
                        str(out)], check=True)  # fmt: skip
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("mp")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--keep", type=Path, default=None)
    a = ap.parse_args()
    import imageio_ffmpeg

    sys.path.insert(0, str(HERE))
    from mediapipe_compare import compare

    ffmpeg = imageio_ffmpeg.get_ffmpeg_exe()
    with tempfile.TemporaryDirectory() as tmp:
        folder = a.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        runs = []
        for name, args in VARIANTS.items():
            video = make(ffmpeg, name, args, folder)
            for seed in a.seeds:
                poses = folder / f"{name.split()[0]}-s{seed}.npz"
                cmd = [sys.executable, "-m", "mocapcam.cli", "run", "video", str(video),
                       "--seed", str(seed), "--no-rerun", "--poses-out", str(poses)]  # fmt: skip
                r = subprocess.run(cmd, check=True, capture_output=True, text=True)
                print(f"{name:<28} seed {seed}: {r.stderr.strip().splitlines()[-1]}")
                runs.append(str(poses))
        print()
        compare(a.mp, runs, SPLIT)


if __name__ == "__main__":
    main()
