"""The medium-range methods on sampled physical plates, against the paper (prints JSON).

    python bench/medium_range.py [--seeds 20]

Computed offset: one set of readings from a random offset in each
generation's working range (G2 28-40 mm, G3 15-35 mm; up to 4 mm lateral and
5 degrees), with each seed's own sampled plates, noise and the A/D; usable
means converged within 5 mm and 15 degrees. Centering: repeated steps from a
random start, the plates moved kinematically (no dynamics); within tolerance
means the paper's short-range bounds, 3 mm lateral and 8 degrees.
The paper: computed offset failed on G2 and worked on G3; centering was the
more robust method on G2 and brought G3 to about 1 mm.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from deploy.paper import centering, computed_offset  # noqa: E402

def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=20)
    args = p.parse_args()
    seeds = range(args.seeds)
    print(json.dumps({
        "benchmark": "medium_range",
        "computed_offset": {"G2": computed_offset("G2", seeds),
                            "G3": computed_offset("G3", seeds)},
        "centering": {"G2": centering("G2", seeds, 0.032), "G3": centering("G3", seeds, 0.025)},
    }, indent=2))


if __name__ == "__main__":
    main()
