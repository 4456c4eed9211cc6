"""Build videomocap/web/three.min.js from the three.js pinned in package.json.

    python scripts/vendor_web.py            # npm ci, then bundle
    python scripts/vendor_web.py --no-install

The viewer's page (videomocap/web/) is plain hand-written HTML/CSS/JS that uses a global
``THREE``; this script is the only place Node.js is needed. It bundles the names listed in
``web-src/three-entry.js`` (three.js core + OrbitControls) with esbuild into one minified
classic script (an IIFE defining ``window.THREE``), because ES modules do not load from
``file://`` and the exported report must. The result is committed, so neither a user nor the
installed wheel needs Node.js. Prints one JSON object: the output's path, size, sha256 and the
three.js version bundled.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ENTRY = REPO / "web-src" / "three-entry.js"
OUTPUT = REPO / "videomocap" / "web" / "three.min.js"
LICENSE = REPO / "videomocap" / "web" / "three.LICENSE.txt"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-install", action="store_true", help="skip `npm ci`")
    args = parser.parse_args(argv)
    if not args.no_install:
        subprocess.run(["npm", "ci", "--no-audit", "--no-fund"], cwd=REPO, check=True)
    version = json.loads((REPO / "node_modules" / "three" / "package.json").read_text())["version"]
    pinned = json.loads((REPO / "package.json").read_text())["devDependencies"]["three"]
    if version != pinned:
        raise SystemExit(f"node_modules has three {version}, package.json pins {pinned}: run npm ci")
    esbuild = REPO / "node_modules" / ".bin" / "esbuild"
    tmp = OUTPUT.with_suffix(".js.tmp")
    subprocess.run(
        [
            str(esbuild),
            str(ENTRY),
            "--bundle",
            "--minify",
            "--format=iife",
            "--global-name=THREE",
            "--target=es2020",
            "--legal-comments=inline",
            f"--banner:js=/* three.js r{version.split('.')[1]} (MIT, Copyright 2010-2026 "
            "three.js authors), bundled by scripts/vendor_web.py from package.json */",
            f"--outfile={tmp}",
        ],
        cwd=REPO,
        check=True,
    )
    code = tmp.read_text(encoding="utf-8")
    # The exported report inlines this file in a <script>: these would end it early.
    for bad in ("</script", "<!--"):
        if bad in code.lower():
            tmp.unlink()
            raise SystemExit(f"bundle contains {bad!r}; it cannot be inlined")
    os.replace(tmp, OUTPUT)
    LICENSE.write_text((REPO / "node_modules" / "three" / "LICENSE").read_text(encoding="utf-8"))
    data = OUTPUT.read_bytes()
    print(
        json.dumps(
            {
                "output": str(OUTPUT.relative_to(REPO)),
                "bytes": len(data),
                "sha256": hashlib.sha256(data).hexdigest(),
                "three": version,
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
