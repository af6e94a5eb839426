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


def test_shoal_solve_is_callable_even_after_its_submodules_are_imported():
    import shoal.solve.epochs  # noqa: F401  rebinds shoal.solve to the package
    from shoal.model import Heartbeat

    assert callable(shoal.solve)
    hbs = [Heartbeat(1, 0.0, 10.0, 0.0, 0.5), Heartbeat(2, 0.5, 10.0, 0.0, 0.5),
           Heartbeat(1, 4.0, 10.0, 0.0, 0.5), Heartbeat(2, 4.5, 10.0, 0.0, 0.5)]
    sol = shoal.solve(hbs, method="speed")
    assert isinstance(sol, shoal.Solution)


def test_georeference_and_sound_speed_are_public_and_load_lazily():
    code = ("import sys, shoal; before = 'shoal.solve.georef' in sys.modules; "
            "f = shoal.georeference; g = shoal.estimate_range_scale; "
            "print(before, f.__module__, g.__module__, shoal.Georeference.__name__, shoal.RangeScale.__name__, "
            "shoal.correct_sound_speed.__module__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "shoal.solve.georef", "shoal.solve.sound_speed", "Georeference", "RangeScale",
                   "shoal.solve.sound_speed"]
    for name in ("Georeference", "georeference", "RangeScale", "estimate_range_scale", "correct_sound_speed"):
        assert name in shoal.__all__


def test_one_sensor_noise_for_the_simulator_the_solver_and_the_bound():
    import dataclasses

    import shoal.solve
    from shoal.eval.crlb import crlb_for_sim

    assert shoal.SensorNoise is shoal.solve.SensorNoise is shoal.SpeedOptions().noise.__class__
    sc = shoal.default_scenario().with_updates(swarm={"n_robots": 4}, duration_s=16.0,
                                               acoustics={"range_noise_m": 0.05}, sensors={"compass_noise_deg": 1.5})
    nz = sc.sensor_noise()
    assert (nz.range_noise_m, nz.compass_noise_deg, nz.speed_noise_frac, nz.depth_noise_m) == (
        0.05, 1.5, sc.sensors.speed_noise_frac, sc.sensors.depth_noise_m)
    # the bound's sensors are the scenario's, with the motion past each last sample known (its smoothing genie)
    b = crlb_for_sim(shoal.simulate(sc, rng=1), cycles=[2])
    assert b.noise == dataclasses.replace(nz, extrapolation_sigma_m=0.0)
    # the solver takes the same object
    assert shoal.SpeedOptions(noise=nz).noise.range_noise_m == 0.05
