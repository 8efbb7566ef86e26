"""A study folder's archive (dcnjax.studies.archive): what --resume needs and nothing else."""

from dcnjax.studies import archive, records


def study_folder(root, name="study"):
    folder = root / name
    for program, steps in (("hopper-dcn", (3, 4)), ("hopper-none", (2,))):
        for step in steps:
            (folder / "checkpoints" / program / str(step)).mkdir(parents=True)
            (folder / "checkpoints" / program / str(step) / "state").write_text(f"{program} {step}")
    # orbax's folder for a checkpoint still being written: newest by number, but not complete
    (folder / "checkpoints" / "hopper-dcn" / "5.orbax-checkpoint-tmp-1").mkdir()
    (folder / "results.jsonl").write_text("{}\n")
    return folder


def test_packing_keeps_each_programs_newest_complete_checkpoint(tmp_path):
    folder = study_folder(tmp_path)
    archive.pack(folder, tmp_path / "a.tar.gz")
    unpacked = archive.unpack(tmp_path / "a.tar.gz", tmp_path / "a")
    assert unpacked == tmp_path / "a" / "study"
    assert sorted(p.name for p in (unpacked / "checkpoints" / "hopper-dcn").iterdir()) == ["4"]
    assert (unpacked / "checkpoints" / "hopper-dcn" / "4" / "state").read_text() == "hopper-dcn 4"
    assert sorted(p.name for p in (unpacked / "checkpoints" / "hopper-none").iterdir()) == ["2"]
    assert (unpacked / "results.jsonl").read_text() == "{}\n"
    assert not (tmp_path / "a.tar.gz.partial").exists()


def test_a_finished_study_is_packed_without_checkpoints(tmp_path):
    folder = study_folder(tmp_path)
    (folder / "table.md").write_text("done")
    archive.pack(folder, tmp_path / "b.tar.gz")
    unpacked = archive.unpack(tmp_path / "b.tar.gz", tmp_path / "b")
    assert not (unpacked / "checkpoints").exists() and (unpacked / "table.md").exists()


def test_command_line(tmp_path, capsys):
    folder = study_folder(tmp_path)
    assert archive.main(["pack", str(folder), str(tmp_path / "state" / "s.tar.gz")]) == 0
    assert "MiB" in capsys.readouterr().out
    assert archive.main(["unpack", str(tmp_path / "state" / "s.tar.gz"), str(tmp_path / "u")]) == 0
    assert (tmp_path / "u" / "study" / "checkpoints" / "hopper-dcn" / "4").is_dir()
    assert archive.main(["pack", str(tmp_path / "nothing"), str(tmp_path / "x.tar.gz")]) == 1
    assert "no such folder" in capsys.readouterr().err
    assert archive.main(["unzip", str(folder), str(tmp_path)]) == 2


def test_a_finished_studys_records_are_compressed_and_an_unfinished_ones_refused(tmp_path, capsys):
    folder = study_folder(tmp_path)
    (folder / "part").mkdir()
    records.append_records(folder / "part" / "results.jsonl", [{"seed": 1}])
    assert archive.main(["compress", str(folder)]) == 1 and "not a finished study" in capsys.readouterr().err
    assert (folder / "results.jsonl").exists()
    (folder / "table.md").write_text("done")
    assert archive.main(["compress", str(folder)]) == 0
    assert sorted(p.relative_to(folder).as_posix() for p in folder.rglob("results.jsonl*")) == [
        "part/results.jsonl.xz", "results.jsonl.xz"]
    assert records.read_records(folder / "part" / "results.jsonl") == [{"seed": 1}]


def test_restore_brings_files_back_from_the_commits_listed(tmp_path, capsys):
    import subprocess
    git = lambda *a: subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *a], cwd=tmp_path,
                                    check=True, capture_output=True, text=True).stdout.strip()
    git("init", "-q")
    (tmp_path / "study").mkdir()
    (tmp_path / "study" / "results.jsonl.xz").write_bytes(b"\xfd7zXZ\x00full")
    git("add", ".")
    git("commit", "-qm", "full")
    commit = git("rev-parse", "HEAD")
    git("rm", "-q", "study/results.jsonl.xz")
    (tmp_path / "full_records.txt").write_text(f"# commit path\n{commit} study/results.jsonl.xz\n")
    assert archive.restore(tmp_path / "full_records.txt", tmp_path) == [tmp_path / "study" / "results.jsonl.xz"]
    assert (tmp_path / "study" / "results.jsonl.xz").read_bytes() == b"\xfd7zXZ\x00full"
    assert git("ls-files") == ""  # git's index left alone: the restored file is not tracked again


def test_save_packs_each_unfinished_study_of_a_root_and_nothing_else(tmp_path, capsys):
    root = tmp_path / "root"
    study_folder(root, "ant")
    study_folder(root, "swimmer")
    (study_folder(root, "hopper") / "table.md").write_text("done")  # finished: nothing to resume
    (root / "notes").mkdir()  # not a study
    assert archive.main(["save", str(root), str(tmp_path / "state")]) == 0
    assert sorted(p.name for p in (tmp_path / "state").iterdir()) == ["ant.tar.gz", "swimmer.tar.gz"]
    assert "ant.tar.gz: " in capsys.readouterr().out
    unpacked = archive.unpack(tmp_path / "state" / "ant.tar.gz", tmp_path / "u")
    assert sorted(p.name for p in (unpacked / "checkpoints" / "hopper-dcn").iterdir()) == ["4"]
    assert archive.save(root / "notes", tmp_path / "none") == [] and not (tmp_path / "none").exists()
