"""Regenerate the SYNTHETIC example dataset of ``istlung compare`` (this folder).

Usage::

    python examples/compare/make_dataset.py            # writes data/, manifest.csv, truth.csv

Deterministic: the same seed gives the same files. The animals, artefacts and
storage are described in ``README.md`` and in
:mod:`istlung.datasets`, which does the work.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from istlung.datasets import make_example_dataset

HERE = Path(__file__).resolve().parent
SEED = 2024


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=HERE, help="target folder")
    parser.add_argument("--seed", type=int, default=SEED, help="seed of animals and artefacts")
    args = parser.parse_args()
    manifest = make_example_dataset(args.out, seed=args.seed)
    print(f"wrote {len(manifest)} synthetic recordings and manifest.csv to {args.out}")


if __name__ == "__main__":
    main()
