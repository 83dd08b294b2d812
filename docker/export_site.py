"""Write the site document of a bundled scenario as YAML: ``python export_site.py NAME OUT``.

The image runs it at build time so the service can load the emulators' site
(``RFIDLOC_SITE_FILES``); the local-topology test runs the same script.
"""

from __future__ import annotations

import sys
from pathlib import Path

from rfidloc.scenarios.schema import load_scenario
from rfidloc.sites import dump_site


def main(argv: list[str]) -> int:
    name, out = argv
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(dump_site(load_scenario(name).site), encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
