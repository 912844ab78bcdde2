"""``skelfuse pose IMAGE... [--json] [--draw OUT.png]``: BlazePose on image files.

With ``--json`` each image gives one line on standard output::

    {"image": PATH, "width": W, "height": H, "persons": [{"presence": p,
     "keypoints": {BLAZEPOSE_NAME: [x, y, visibility]}, "joints": {SKELFUSE_JOINT: [x, y]},
     "world": {BLAZEPOSE_NAME: [x, y, z]}}]}

x and y in pixels of the original image, visibility a probability, ``persons`` empty
where nobody is found. Without ``--json`` a short summary per image. Logs go to standard
error. ``--draw OUT.png`` writes the skeleton over the image (with several images, one
file each: ``OUT_<image name>.png``).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any, TextIO

import numpy as np
from numpy.typing import NDArray

from skelfuse.errors import FatalError, InputError
from skelfuse.pose.blazepose import BLAZEPOSE_NAMES, BlazePose, Pose
from skelfuse.skeleton import Joint, from_blazepose

_BONES = (
    (11, 12),
    (11, 13),
    (13, 15),
    (12, 14),
    (14, 16),
    (11, 23),
    (12, 24),
    (23, 24),
    (23, 25),
    (25, 27),
    (24, 26),
    (26, 28),
    (0, 11),
    (0, 12),
)


MAX_PEOPLE = 8
"""The most people ``skelfuse pose`` lists in one image."""


def read_rgb(path: Path) -> NDArray[np.uint8]:
    """An image file as RGB uint8 ``(H, W, 3)``; InputError naming the file otherwise."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as img:
            return np.asarray(img.convert("RGB"), dtype=np.uint8)
    except FileNotFoundError:
        raise InputError(str(path), "no such image file") from None
    except (UnidentifiedImageError, OSError) as e:
        raise InputError(str(path), f"not an image this build can read ({e})") from None


def video_frames(target: str, what: str) -> Iterator[NDArray[np.uint8]]:
    """RGB frames of a video file or a V4L2 device (``/dev/video0``), read one at a time;
    FatalError naming ``what`` when it cannot be opened."""
    import cv2

    cap = cv2.VideoCapture(target)
    if not cap.isOpened():
        raise FatalError(f"{what}: cannot open video {target} (a file OpenCV reads, or a device)")
    try:
        while True:
            ok, bgr = cap.read()
            if not ok:
                return
            yield np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), dtype=np.uint8)
    finally:
        cap.release()


def pose_to_dict(pose: Pose) -> dict[str, Any]:
    """One person of the ``--json`` line."""
    kp, world = pose.keypoints, pose.world
    joints2d = from_blazepose(kp[:, :2])
    return {
        "presence": round(pose.presence, 4),
        "keypoints": {
            n: [round(float(kp[i, 0]), 2), round(float(kp[i, 1]), 2), round(float(kp[i, 2]), 4)]
            for i, n in enumerate(BLAZEPOSE_NAMES)
        },
        "joints": {
            j.key: [round(float(joints2d[j, 0]), 2), round(float(joints2d[j, 1]), 2)]
            for j in Joint
            if np.isfinite(joints2d[j]).all()
        },
        "world": {n: [round(float(v), 4) for v in world[i]] for i, n in enumerate(BLAZEPOSE_NAMES)},
    }


def draw(image: NDArray[np.uint8], poses: list[Pose], out: Path) -> None:
    """The skeleton over the image: bones in green, landmarks red (visible) or yellow."""
    from PIL import Image, ImageDraw

    im = Image.fromarray(image)
    d = ImageDraw.Draw(im)
    r = max(2, round(max(image.shape[:2]) / 200))
    for pose in poses:
        kp = pose.keypoints
        for a, b in _BONES:
            d.line([tuple(kp[a, :2]), tuple(kp[b, :2])], fill=(0, 220, 0), width=r)
        for x, y, v in kp:
            colour = (255, 0, 0) if v >= 0.5 else (255, 220, 0)
            d.ellipse([x - r, y - r, x + r, y + r], outline=colour, width=max(1, r // 2))
    out.parent.mkdir(parents=True, exist_ok=True)
    im.save(out)


def run(
    paths: list[Path], models: Path, as_json: bool, draw_to: Path | None, out: TextIO = sys.stdout
) -> int:
    """``skelfuse pose``: every image in turn (each alone: no tracking between files),
    every person in it (up to :data:`MAX_PEOPLE`)."""
    model = BlazePose(models, max_people=MAX_PEOPLE)
    for path in paths:
        image = read_rgb(path)
        model.reset()
        poses = model.people(image)
        if as_json:
            h, w = image.shape[:2]
            persons = [pose_to_dict(p) for p in poses]
            line = {"image": str(path), "width": int(w), "height": int(h), "persons": persons}
            out.write(json.dumps(line, separators=(",", ":")) + "\n")
        else:
            presences = ", ".join(f"{p.presence:.2f}" for p in poses)
            found = (
                "nobody"
                if not poses
                else f"a person (presence {presences})"
                if len(poses) == 1
                else f"{len(poses)} people (presence {presences})"
            )
            out.write(f"{path}: {image.shape[1]}x{image.shape[0]}, {found}\n")
        if draw_to is not None:
            target = (
                draw_to
                if len(paths) == 1
                else draw_to.with_name(f"{draw_to.stem}_{path.stem}{draw_to.suffix or '.png'}")
            )
            draw(image, poses, target)
            sys.stderr.write(f"[pose] drew {target}\n")
    out.flush()
    return 0
