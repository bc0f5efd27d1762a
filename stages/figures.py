"""Stage `figures`: every setting's figures as PNG under reports/figures/.

Usage: python -m stages.figures
(Each mask set's sample sheet is preprocessing's: ``reports/samples/``.)
"""

from __future__ import annotations

import numpy as np

from pipeline.atomic import atomic_dir
from pipeline.figures import (
    evolution_figure,
    grid_image,
    meanshape_figure,
    qualitative_figure,
    save_png,
    weights_figure,
)
from pipeline.reports import figure_name
from pipeline.settings import base_settings, read_alias, tables_of
from stages.common import MODELS, REPORTS, params_or_exit

FIGURES = REPORTS / "figures"


def main() -> None:
    params = params_or_exit()
    with atomic_dir(FIGURES) as tmp:
        for name in base_settings(params):  # seed replicas: in the tables only
            npz = REPORTS / "eval" / name / "figures.npz"
            if not npz.exists():
                alias = read_alias(MODELS / name)
                note = alias["reason"] if alias is not None else "not evaluated"
                for kind in ("meanshapes", "qualitative", "evolution", "weights"):
                    save_png(
                        grid_image([[np.ones((3, 8, 8))]], [note[:18]]),
                        tmp / figure_name(kind, name),
                    )
                continue
            with np.load(npz) as z:
                arrays = {k: z[k] for k in z.files}
            meanshape_figure(
                arrays,
                tmp / figure_name("meanshapes", name),
                name,
                tables_of(name),
                params.settings[name].classes,
            )
            qualitative_figure(arrays, tmp / figure_name("qualitative", name))
            weights_figure(arrays, tmp / figure_name("weights", name), name)
            if not evolution_figure(
                MODELS / name, tmp / figure_name("evolution", name)
            ):
                save_png(
                    grid_image([[np.ones((3, 8, 8))]], ["no artifacts"]),
                    tmp / figure_name("evolution", name),
                )
    print(f"wrote {len(list(FIGURES.glob('*.png')))} figures to {FIGURES}")


if __name__ == "__main__":
    main()
