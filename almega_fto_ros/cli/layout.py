"""``foxglove_layout``: write the Foxglove layout of the live view (``bringup --live``).

The layout (:func:`~almega_fto_ros.system.live_layout.layout_json`): one plot per joint of
the estimate against the applied disturbance, the collision flag, the wrench at the tool
frame, and a 3D panel (the arm and the contact markers); what Foxglove imports ("Import
layout"). The packaged files are ``config/foxglove_layout.json`` (3 axes: the paper's
scenarios) and ``config/foxglove_layout_almega16.json`` (6 axes); a test checks that they
are what this command writes.

Examples::

    foxglove_layout --joints 3 -o config/foxglove_layout.json
    foxglove_layout --joints 6 --namespace /left_arm -o left_arm_layout.json
"""

import argparse
import sys
from pathlib import Path
from typing import List, Optional

from ..errors import AlmegaFtoError
from ..system.live_layout import layout_json


def main(argv: Optional[List[str]] = None) -> int:
    """Console-script entry point."""
    ap = argparse.ArgumentParser(prog='foxglove_layout', description=__doc__.split('\n\n')[0])
    ap.add_argument('--joints', type=int, default=3, help='axes of the arm (default 3)')
    ap.add_argument('--namespace', default='', help="the system's namespace (bringup "
                                                    '--namespace)')
    ap.add_argument('--base-frame', default='base_link',
                    help="the 3D panel's fixed frame (default base_link)")
    ap.add_argument('-o', '--output', help='file to write (default: stdout)')
    args = ap.parse_args(argv)
    try:
        text = layout_json(args.joints, args.namespace, args.base_frame)
    except AlmegaFtoError as exc:
        print(f'foxglove_layout: error: {exc}', file=sys.stderr)
        return 2
    if args.output:
        Path(args.output).write_text(text, encoding='utf-8')
    else:
        sys.stdout.write(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
