"""The public surface: pinned, sorted, importable, and light to import."""

import subprocess
import sys

import shoal


def test_all_is_sorted_and_importable():
    assert shoal.__all__ == sorted(shoal.__all__)
    for name in shoal.__all__:
        assert getattr(shoal, name) is not None


def test_heavy_extras_are_not_imported_by_the_package_or_the_cli():
    code = ("import sys, shoal, shoal.cli; heavy = ['sklearn', 'cvxpy', 'gtsam', 'matplotlib', 'plotly', "
            "'dask', 'pyarrow', 'numba', 'playwright']; print([m for m in heavy if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
