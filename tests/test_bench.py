"""The benchmark script: one tiny in-process run, and its handling of bad input."""

import json

import jax
import pytest

from mjx_toolgym import bench


def test_small_run_writes_positive_throughputs(tmp_path, monkeypatch):
    # Keep the test session's compilation cache (conftest) rather than the user's.
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", jax.config.jax_compilation_cache_dir)
    argv = ["--num-envs", "2", "--steps", "3", "--classic-steps", "50", "--repeats", "1"]
    assert bench.main([*argv, "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "bench_normal_wrench_jax.json").read_text())
    (row,) = result["mjx"]
    assert row["num_envs"] == 2
    for part in (row["env"], row["bare"], *result["classic"]):
        assert part["env_steps_per_s"] > 0 and part["physics_steps_per_s"] > 0
    assert row["env_over_bare"] > 0
    assert {"date", "command", "versions", "device", "cpu_count"} <= set(result)
    table = (tmp_path / "bench_normal_wrench_jax.md").read_text()
    assert "| MJX env (auto-reset) | 2 |" in table


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["--num-envs", "0"], "--num-envs"),
        (["--num-envs", "a"], "--num-envs"),
        (["--tool", "hammer"], "--tool"),
    ],
)
def test_bad_input_exits_2_naming_the_flag(argv, flag, capsys):
    with pytest.raises(SystemExit) as exit_info:
        bench.main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert flag in err and argv[1] in err and err.count("\n") == 1
