"""``lipcap bench register --workdir``: a kept take is reused only for the settings it was rendered with."""

from __future__ import annotations

from lipcap.cli import main


def test_bench_workdir_with_a_take_of_another_width_is_refused_not_reused(tmp_path, capsys):
    work = tmp_path / "bw"
    take = work / "take"
    # the take the bench keeps in --workdir, as an earlier `bench register --width 64` rendered it
    assert main(["rig", "render", "--seconds", str(2 / 60), "--width", "64", "--height", "48", "--seed", "5",
                 "--jobs", "1", "--out", str(take)]) == 0
    image = take / "images" / "left_ir0" / "000000.png"
    before = image.read_bytes()
    capsys.readouterr()
    rc = main(["bench", "register", "--workdir", str(work), "--seconds", str(2 / 60), "--width", "96", "--height", "48",
               "--json"])
    cap = capsys.readouterr()
    err = cap.err.strip().splitlines()
    assert rc == 1 and cap.out == ""
    assert len(err) == 1 and err[0].startswith("lipcap: error:") and "Traceback" not in cap.err
    assert str(take) in err[0] and "width" in err[0] and "--workdir" in err[0]
    assert image.read_bytes() == before and not (take / "surfaces").exists()
