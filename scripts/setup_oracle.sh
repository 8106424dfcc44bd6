#!/usr/bin/env bash
# The Python "oracle" environment used only to regenerate parity fixtures (tests/fixtures/dit/, tests/fixtures/fomovla/):
# PyTorch, diffusers and HF transformers from PyPI. CI does not need it: the fixtures are committed and the Rust
# tests read them with libtorch alone. ~3 GB download (PyPI's Linux torch pulls its CUDA wheels).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv-oracle/bin/python ]; then
  python3 -m venv .venv-oracle
fi
WHEELS=()
[ -d .deps/oracle-wheels ] && WHEELS=(--find-links .deps/oracle-wheels)
.venv-oracle/bin/python -m pip install -q "${WHEELS[@]}" torch==2.15.0 diffusers==0.42.1 transformers==5.23.0 tokenizers==0.23.3 safetensors==0.8.0 numpy pillow==13.0.0
echo "oracle ready: .venv-oracle/bin/python tests/support/make_dit_fixture.py; .venv-oracle/bin/python tests/support/make_fomovla_fixture.py"
