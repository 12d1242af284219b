#!/usr/bin/env bash
# Re-pin requirements/constraints.txt: install the project's extras unconstrained into a fresh
# virtual environment, then freeze it. Run from the repository root; review the diff, run
# `bash .ci/run`, and commit the new file together with any code change the new versions need.
set -euo pipefail
cd "$(dirname "$0")/.."
venv="$(mktemp -d)/venv"
python3 -m venv "$venv"
# The CPU wheel first, so that nothing below can pull a CUDA build of torch.
"$venv/bin/python" -m pip install --quiet torch==2.13.0
"$venv/bin/python" -m pip install --quiet -e ".[all,dev,gpu]"
{
  echo "# Exact versions of everything CI and README's install put into the environment (extras all, dev, gpu)."
  echo "# Used as pip constraints: pip install -c requirements/constraints.txt -e \".[all,dev]\"."
  echo "# Regenerate with scripts/update-constraints.sh (see README, \"Pinned versions\")."
  "$venv/bin/python" -m pip freeze --exclude-editable | grep -v -E '^(ontrack|pip)==' \
    | sed -E 's/^torch==([0-9.]+)\+cpu$/torch==\1/'
} > requirements/constraints.txt
rm -rf "$(dirname "$venv")"
echo "requirements/constraints.txt: $(grep -vc '^#' requirements/constraints.txt) pins"
