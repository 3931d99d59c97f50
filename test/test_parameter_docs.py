"""docs/parameters.md must say what the nodes declare (regenerate with tools/param_docs.py)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))

import param_docs  # noqa: E402


def test_parameter_docs_match_the_node_schemas():
    assert param_docs.DOC.read_text() == param_docs.render(), \
        "docs/parameters.md is stale: run `python tools/param_docs.py`"
