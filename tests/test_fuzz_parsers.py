"""Property-based tests of every parser: bad input gives the project's own error, nothing else.

Each parser gets inputs near its format (the right tokens in the wrong numbers,
NaN, huge or odd numbers, comments, stray keys) and arbitrary bytes. A parser
may accept an input (many generated ones are valid); what it must never do is
raise anything but an AfmapError subclass (DataError, ConfigError, ...), which
the command line prints as one line naming the file and line.

The strategies and checks (`PARSERS`) are benchmarks/fuzz_targets.py's. FUZZ_EXAMPLES
(default 2000) sets the examples per parser; benchmarks/fuzz_parsers.py runs the same
PARSERS with 100k each.
"""
from __future__ import annotations

import os

import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402

from afmap_core.errors import AfmapError  # noqa: E402
from benchmarks.fuzz_targets import PARSERS  # noqa: E402

#: Minutes-scale module: left out of the fast tier (`make test-fast`).
pytestmark = pytest.mark.slow

EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "2000"))
SETTINGS = dict(deadline=None, database=None, derandomize=True,
                suppress_health_check=list(HealthCheck))


def only_own_errors(check):
    """Run check(x); an AfmapError is a fine answer to bad input, anything else fails."""
    def run(x):
        try:
            check(x)
        except AfmapError:
            pass
    return run


def fuzz(name: str, examples: int = EXAMPLES, **options):
    """The hypothesis test of parser `name` (options: more hypothesis settings)."""
    strategy, check = PARSERS[name]
    return settings(max_examples=examples, **{**SETTINGS, **options})(
        given(strategy)(only_own_errors(check)))


@pytest.mark.parametrize("name", sorted(PARSERS))
def test_parser_gives_only_its_own_errors(name):
    fuzz(name)()
