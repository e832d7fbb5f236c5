"""`socdiff CMD --config FILE.json`: options from a file, the command line wins, bad files are exit 3."""
import json

from socdiff_jax import cli


def _parsed(argv, tmp_path, cfg):
    p = tmp_path / "cfg.json"
    p.write_text(json.dumps(cfg))
    subs: dict = {}
    parser = cli.build_parser(subs)
    full = argv + ["--config", str(p)]
    cmd, path = cli._config_arg(full, subs)
    cli._apply_config(subs[cmd], path)
    return parser.parse_args(full)


def test_config_sets_defaults_and_flags_override(tmp_path):
    a = _parsed(["evaluate", "--k", "32"], tmp_path, {"set": "both", "k": 8, "n": 5, "select": "spread", "chunk": "4"})
    assert (a.set, a.k, a.n, a.select, a.chunk) == ("both", 32, 5, "spread", 4)  # --k on the line wins


def test_bad_config_files_exit_3(tmp_path, capsys):
    bad = {"unknown.json": {"no_such_option": 1}, "choice.json": {"set": "global", "select": "random"},
           "list.json": [1, 2], "type.json": {"set": "global", "k": "many"}}
    for name, body in bad.items():
        p = tmp_path / name
        p.write_text(json.dumps(body))
        assert cli.main(["evaluate", "--config", str(p)]) == cli.EXIT_BAD_INPUT, name
        err = capsys.readouterr().err
        assert "--config" in err and name in err, err
    (tmp_path / "torn.json").write_text('{"k": ')
    assert cli.main(["evaluate", "--config", str(tmp_path / "torn.json")]) == cli.EXIT_BAD_INPUT
    assert cli.main(["evaluate", "--config", str(tmp_path / "missing.json")]) == cli.EXIT_BAD_INPUT


def test_deterministic_flag_reaches_xla_flags(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=1")
    subs: dict = {}
    parser = cli.build_parser(subs)
    assert parser.parse_args(["plan", "p.json", "--out", "t.json", "--deterministic"]).deterministic
    cli.enable_deterministic()
    cli.enable_deterministic()  # idempotent
    import os

    flags = os.environ["XLA_FLAGS"].split()
    assert flags == ["--xla_force_host_platform_device_count=1", cli.DETERMINISTIC_FLAG]
