"""The console script: bad input ends in one clear line and a non-zero exit code."""

from pathlib import Path

from jaxgrasp import cli

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def test_unknown_config_key_names_itself(capsys):
    rc = cli.main(["train", "--config", str(CONFIGS / "ci_tiny.py"), "--set", "train.stepz=1"])
    assert rc == 1
    assert "unknown config key 'train.stepz'" in capsys.readouterr().err


def test_missing_data_folder_is_reported_before_compiling(tmp_path, capsys):
    missing = tmp_path / "nowhere"
    rc = cli.main(["train", "--config", str(CONFIGS / "ci_tiny.py"), "--set",
                   f"data.root='{missing}'", "--workdir", str(tmp_path / "run")])
    assert rc == 1
    assert str(missing) in capsys.readouterr().err


def test_no_command_prints_help(capsys):
    assert cli.main([]) == 2
    assert "make-dataset" in capsys.readouterr().out


def test_export_into_a_folder_of_other_files_is_refused_before_training(tmp_path, capsys):
    target = tmp_path / "photos"
    target.mkdir()
    (target / "a.jpg").write_bytes(b"x")
    rc = cli.main(["train", "--config", f"{CONFIGS / 'ci_tiny.py'}:v1", "--workdir",
                   str(tmp_path / "run"), "--export", str(target), "--allow-config-change"])
    assert rc == 1
    assert f"--export {target}" in capsys.readouterr().err
    assert (target / "a.jpg").read_bytes() == b"x" and not (tmp_path / "run").exists()


def test_train_help_says_a_config_file_is_code(capsys):
    try:
        cli.main(["train", "--help"])
    except SystemExit as stop:
        assert stop.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "The file is Python and runs as it is loaded: use only config files from a trusted " \
           "source" in text


def test_benchmark_execute_refuses_bad_counts_before_any_work(tmp_path, capsys):
    for flag in ("--top", "--limit", "--workers"):
        rc = cli.main(["benchmark", "execute", str(tmp_path / "nowhere"), flag, "0"])
        assert rc == 1
        assert f"{flag}: expected a positive number, got 0" in capsys.readouterr().err


def test_benchmark_execute_names_a_folder_that_holds_no_benchmark(tmp_path, capsys):
    assert cli.main(["benchmark", "execute", str(tmp_path)]) == 1
    assert "meta.json: not found" in capsys.readouterr().err
