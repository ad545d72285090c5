#!/usr/bin/env python3
"""Generate a substation site (map + site YAML): ``mission.site.sitegen`` as a script.

    python tools/gen_site.py OUT_DIR [--width-m 120] [--height-m 80] [--resolution 0.1]
        [--points 30] [--robots 2] [--planning-resolution 0.1] [--clutter SPACING_M] [--speeds V1,V2,...]
"""

import sys

from mission.site.sitegen import main

if __name__ == "__main__":
    sys.exit(main())
