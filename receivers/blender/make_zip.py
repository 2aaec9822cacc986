#!/usr/bin/env python3
"""Zip the add-on for Blender's Preferences > Add-ons > Install (Install from Disk in 4.2+).

    python3 receivers/blender/make_zip.py [OUT.zip]   (default: facecast_blender.zip here)
"""

import os
import sys
import zipfile

HERE = os.path.dirname(os.path.abspath(__file__))
PACKAGE = "facecast_blender"


def make_zip(out):
    src = os.path.join(HERE, PACKAGE)
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        for name in sorted(os.listdir(src)):
            if name.endswith(".py"):
                z.write(os.path.join(src, name), "%s/%s" % (PACKAGE, name))
    return out


if __name__ == "__main__":
    print(make_zip(sys.argv[1] if len(sys.argv) > 1 else os.path.join(HERE, PACKAGE + ".zip")))
