"""The test order of tests/conftest.py: the longest modules first (CI wall time)."""

from tests.conftest import LONGEST_FIRST, ROOT, _module_rank


def test_the_longest_modules_exist():
    for path in LONGEST_FIRST:  # a renamed module would silently fall back to last
        assert (ROOT / path).is_file(), path


def test_the_session_runs_the_longest_modules_first(request):
    ranks = [_module_rank(item) for item in request.session.items]
    assert ranks == sorted(ranks)
