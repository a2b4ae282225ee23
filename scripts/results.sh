#!/bin/sh
# Regenerates docs/results.md and docs/plots/*.svg from seeded runs of
# `recal simulate` (release build). Standard tools only: cargo and python3.
set -eu
cd "$(dirname "$0")/.."
cargo build --release --bin recal
python3 scripts/results.py target/release/recal
echo "wrote docs/results.md and docs/plots/"
