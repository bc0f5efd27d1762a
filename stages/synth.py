"""Stage `synth@<family>`: generate the synthetic benchmark (p3d-like or birds).

Usage: python -m stages.synth p3d|cub
With ``data.source: real`` it writes only a note: the real importers feed the graph.
"""

from __future__ import annotations

import sys

from pipeline.atomic import atomic_dir, write_json
from pipeline.data.synth import generate
from stages.common import DATA, params_or_exit


def main(family: str) -> None:
    params = params_or_exit()
    out = DATA / "synth" / family
    if params.data.source != "synthetic":
        with atomic_dir(out) as tmp:
            write_json(
                tmp / "meta.json",
                {"skipped": "data.source is real; see import@" + family},
            )
        return
    meta = generate(out, family, params.data.synth)
    print(f"synth@{family}: {meta.get('counts', meta)}")


if __name__ == "__main__":
    main(sys.argv[1])
