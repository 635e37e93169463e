"""``fleetmap demo``'s handling of a reused --out folder: a new run deletes the state the
previous one left (and only in a demo's folder); --resume starts robots where they ended."""

from __future__ import annotations

from pathlib import Path

from fleetmap.demo import MARKER, _clear_state, _resumed_starts


def _demo_folder(out: Path) -> None:
    (out / "config").mkdir(parents=True)
    (out / "config" / "server.toml").write_text(f"{MARKER}\n[server]\n")
    for d in ("server", "r1", "r12", "logs"):
        (out / d).mkdir()
        (out / d / "x.state").write_text("old")
    (out / "report.json").write_text("{}")


def test_a_new_run_deletes_the_previous_runs_state_only(tmp_path: Path) -> None:
    _demo_folder(tmp_path)
    (tmp_path / "robots").mkdir()  # not a state folder name
    assert _clear_state(tmp_path) is None
    assert not (tmp_path / "server").exists() and not (tmp_path / "r1").exists()
    assert not (tmp_path / "r12").exists()
    for kept in ("logs/x.state", "report.json", "config/server.toml", "robots"):
        assert (tmp_path / kept).exists(), kept


def test_a_folder_that_is_not_a_demos_is_refused_untouched(tmp_path: Path) -> None:
    (tmp_path / "server").mkdir()
    (tmp_path / "server" / "precious").write_text("keep me")
    problem = _clear_state(tmp_path)
    assert problem is not None and "server" in problem and "config" in problem
    assert (tmp_path / "server" / "precious").read_text() == "keep me"
    (tmp_path / "config").mkdir()
    (tmp_path / "config" / "server.toml").write_text("[server]\n")  # someone else's
    assert _clear_state(tmp_path) is not None
    assert (tmp_path / "server" / "precious").exists()


def test_an_empty_folder_needs_nothing(tmp_path: Path) -> None:
    assert _clear_state(tmp_path) is None


def test_resumed_robots_start_where_their_truth_log_ended(tmp_path: Path) -> None:
    (tmp_path / "r1").mkdir()
    (tmp_path / "r1" / "truth.csv").write_text(
        "# robot r1 start 1.0 2.0 0.0\nt,true_x,true_y,true_theta,est_x,est_y,est_theta\n"
        "0.0,1.0,2.0,0.0,0,0,0\n5.0,3.5,2.5,1.25,2.5,0.5,1.25\n"
    )
    starts = [(1.0, 2.0, 0.0), (4.0, 4.0, 0.5)]
    assert _resumed_starts(tmp_path, starts) == [(3.5, 2.5, 1.25), (4.0, 4.0, 0.5)]
