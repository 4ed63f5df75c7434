"""`imavatar-view --drive SOURCE`: the driver's flags, the drive command's where they make sense here."""
from __future__ import annotations

import argparse

from .drive_thread import DriveOptions

WEBCAM_HINT = "a webcam is live: drive it in the window, or record it first with `imavatar drive`"


def add_drive_arguments(parser) -> None:
    from imavatar.commands.drive import add_driver_options

    g = parser.add_argument_group("driving (--drive)")
    g.add_argument("--drive", metavar="webcam|webcam:N|VIDEO",
                   help="the avatar follows this face: a camera (the newest frame) or a video file (every frame; "
                        "headless: each frame rendered in order)")
    g.add_argument("--driver-subject", default=None, metavar="builtin:space|builtin:K",
                   help="the head the driver's face is fitted with (default builtin:space, its shape fitted)")
    add_driver_options(g)  # --driver-data, --focal, the mode, scale, filter and fit flags of `imavatar drive`
    g.add_argument("--drive-record", metavar="DIR", default=None,
                   help="headless: also write the drive's files to DIR (retargeted.json replays with --sequence)")
    g.add_argument("--mediapipe-python", default=None, metavar="PATH", help=argparse.SUPPRESS)


def drive_options(args) -> DriveOptions | None:
    """The parsed flags -> DriveOptions (None without --drive)."""
    from imavatar.commands._options import config_from_args
    from imavatar.commands.drive import defaults
    from imavatar.errors import ImavatarError

    if args.drive is None:
        for flag in ("driver_data", "driver_subject", "focal", "drive_record"):
            if getattr(args, flag) is not None:
                raise ImavatarError(f"--{flag.replace('_', '-')} needs --drive SOURCE")
        return None
    if args.sequence:
        raise ImavatarError("--drive and --sequence both move the avatar; pass one")
    if args.headless:
        from imavatar.drive.sources import WEBCAM

        if WEBCAM.match(args.drive):
            raise ImavatarError(f"--headless --drive {args.drive}: headless driving takes a video file ({WEBCAM_HINT})")
    elif args.drive_record is not None:
        raise ImavatarError("--drive-record is for --headless; in the window the Drive panel's record button "
                            "writes to --out-dir")
    return DriveOptions(args.drive, config_from_args(args, defaults()).check(), args.driver_subject,
                        args.driver_data, args.focal, args.mediapipe_python)
