"""In CI a skipped test fails the run (tests/conftest.py): a skip is a check turned off."""

from pathlib import Path

pytest_plugins = ["pytester"]

CONFTEST = Path(__file__).resolve().parent / "conftest.py"


def test_a_skip_fails_in_ci_and_only_there(pytester, monkeypatch):
    pytester.makeconftest(CONFTEST.read_text())
    pytester.makepyfile(test_probe="""
        import pytest

        def test_without_its_data():
            pytest.skip("third-party test data not found")

        @pytest.fixture
        def tool():
            pytest.skip("node is not installed")

        def test_without_its_tool(tool):
            pass

        def test_that_runs():
            assert True
    """)
    monkeypatch.setenv("CI", "true")
    r = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    r.assert_outcomes(passed=1, failed=1, errors=1)
    assert "skipped in CI" in r.stdout.str()
    monkeypatch.delenv("CI")
    r = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    r.assert_outcomes(passed=1, skipped=2)
