"""The test order of tests/conftest.py: the longest modules first (CI wall time), and
the modules that share the tiny graph's run on one worker."""

from tests.conftest import (
    LONGEST_FIRST,
    ROOT,
    TINY_GRAPH,
    TinyGraphScheduling,
    _module_rank,
    module_group,
)


def test_the_longest_modules_exist():
    for path in LONGEST_FIRST:  # a renamed module would silently fall back to last
        assert (ROOT / path).is_file(), path


def test_the_session_runs_the_longest_modules_first(request):
    ranks = [_module_rank(item) for item in request.session.items]
    assert ranks == sorted(ranks)


def test_the_tiny_graph_modules_are_one_unit_of_the_file_scheduler():
    split = TinyGraphScheduling._split_scope
    groups = {split(None, f"{path}::test_x[a@b]") for path in TINY_GRAPH}
    assert groups == {"tiny-graph"}
    other = "tests/stages/test_slurm_tiny.py::test_x"
    assert (
        split(None, other) == module_group(other) == "tests/stages/test_slurm_tiny.py"
    )
