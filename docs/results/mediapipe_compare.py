"""mocapcam's poses on a real clip against MediaPipe Pose's world landmarks (issue 10: "its
world landmarks are a usable reference on real videos that have no ground truth").

1. MediaPipe in an environment of its own (it pulls opencv-contrib-python):
       python -m venv /tmp/mpenv && /tmp/mpenv/bin/pip install mediapipe==0.10.14
       /tmp/mpenv/bin/python docs/results/mediapipe_compare.py landmarks VIDEO MP.npz
2. mocapcam, per tracker seed:
       mocapcam run video VIDEO --seed S --no-rerun --poses-out P_S.npz
3.     python docs/results/mediapipe_compare.py compare MP.npz P_0.npz P_1.npz ... [--split F]
   prints per run: frames where both have a pose, the pelvis heading's disagreement (> 90 deg
   share, median), the hip-centred error of 12 limb joints (shoulders, elbows, wrists, hips,
   knees, ankles; MediaPipe's skeleton is not ours, so this is a relative figure) and joint
   jumps > 200 mm between consecutive frames; with --split F also before / from frame F.
Headings: atan2(f_x, f_z) of the hips' forward axis in camera axes (x right, y down, z
forward), MediaPipe's world landmarks taken in the same axes.
"""

from __future__ import annotations

import sys

import numpy as np

OURS = ["UpperArm_L", "UpperArm_R", "LowerArm_L", "LowerArm_R", "Hand_L", "Hand_R"]
OURS += ["UpperLeg_L", "UpperLeg_R", "LowerLeg_L", "LowerLeg_R", "Foot_L", "Foot_R"]
MP = [11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28]  # MediaPipe Pose landmark indices


def landmarks(video: str, out: str) -> None:
    import cv2
    import mediapipe as mp

    cap = cv2.VideoCapture(video)
    pose = mp.solutions.pose.Pose(static_image_mode=False, model_complexity=1)
    world, image, ok = [], [], []
    while True:
        r, img = cap.read()
        if not r:
            break
        res = pose.process(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
        ok.append(res.pose_world_landmarks is not None)
        lm = res.pose_world_landmarks.landmark if ok[-1] else None
        world.append(np.array([[p.x, p.y, p.z] for p in lm]) if lm else np.full((33, 3), np.nan))
        li = res.pose_landmarks.landmark if res.pose_landmarks is not None else None
        h, w = img.shape[:2]  # image landmarks in pixels, and their visibility
        image.append(
            np.array([[p.x * w, p.y * h, p.visibility] for p in li])
            if li
            else np.full((33, 3), np.nan)
        )
    np.savez(out, ok=np.array(ok), world=np.array(world), image=np.array(image))
    print(f"{out}: {len(ok)} frames, a pose in {int(np.sum(ok))}")


def heading(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    f = np.cross(left - right, [0.0, -1.0, 0.0])
    return np.degrees(np.arctan2(f[..., 0], f[..., 2]))


def compare(mp_path: str, runs: list[str], split: int | None) -> None:
    from mocapcam.pose import PoseSpace

    m = np.load(mp_path)
    W = m["world"][:, :, :3] * 1000.0
    h_mp = heading(W[:, 23], W[:, 24])
    Wc = W[:, MP] - 0.5 * (W[:, 23] + W[:, 24])[:, None]
    head = f"{'run':<28} {'output':<9} {'frames':>6} {'>90%':>6} {'median':>7}"
    print(f"{head} {'12-joint mm':>12} {'jumps':>6}")
    for path in runs:
        a = np.load(path, allow_pickle=True)
        space = PoseSpace.from_json(str(a["pose_space"]))
        names = list(a["joint_names"])
        li, ri = names.index("UpperLeg_L"), names.index("UpperLeg_R")
        oi = [names.index(n) for n in OURS]
        for key in ("pose", "smoothed"):
            X = a[key].astype(np.float64)
            ok = np.isfinite(X).all(1) & a["tracked"] & m["ok"]
            J = np.full((len(X), len(names), 3), np.nan)
            J[ok] = space.joints_camera(X[ok])
            dh = np.abs((heading(J[:, li], J[:, ri]) - h_mp + 180.0) % 360.0 - 180.0)
            err = np.linalg.norm(J[:, oi] - 0.5 * (J[:, li] + J[:, ri])[:, None] - Wc, axis=2).mean(
                1
            )
            step = np.linalg.norm(np.diff(J, axis=0), axis=2).max(1)
            f = np.arange(len(X))
            parts = [("all", ok)]
            if split is not None:
                parts += [(f"<{split}", ok & (f < split)), (f">={split}", ok & (f >= split))]
            for name, s in parts:
                both = s[1:] & s[:-1]
                print(
                    f"{path.split('/')[-1] + ' ' + name:<28} {key:<9} {int(s.sum()):>6} "
                    f"{100 * np.mean(dh[s] > 90):>6.1f} {np.median(dh[s]):>7.0f} "
                    f"{np.mean(err[s]):>12.0f} {int((step[both] > 200).sum()):>6}"
                )


if __name__ == "__main__":
    if sys.argv[1] == "landmarks":
        landmarks(sys.argv[2], sys.argv[3])
    else:
        args = sys.argv[2:]
        split = None
        if "--split" in args:
            i = args.index("--split")
            split = int(args[i + 1])
            del args[i : i + 2]
        compare(args[0], args[1:], split)
