"""A folder written under a temporary name and published by rename: whole or absent, and what a
killed run left of it never reused silently."""

from __future__ import annotations

import pytest

from perception.dataset.collection_plan import new_dataset_dir
from perception.dataset.staged_dir import leftovers, staged_dir
from perception.errors import DatasetError


class Refused(Exception):
    pass


def test_a_folder_appears_under_its_name_only_when_the_body_ends(tmp_path) -> None:
    final = tmp_path / "d"
    with staged_dir(final, False, Refused) as partial:
        (partial / "a.txt").write_text("a")
        assert not final.exists() and leftovers(final) == [partial]
        assert partial.name.startswith("d.partial-")
    assert (final / "a.txt").read_text() == "a" and leftovers(final) == []


def test_a_body_that_raises_leaves_nothing(tmp_path) -> None:
    final = tmp_path / "d"
    with pytest.raises(KeyboardInterrupt), staged_dir(final, False, Refused) as partial:
        (partial / "a.txt").write_text("a")
        raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


def test_what_a_killed_run_left_is_refused_or_discarded_with_overwrite(tmp_path) -> None:
    final = tmp_path / "d"
    killed = tmp_path / "d.partial-0123abcd"  # a run killed while writing: no one removed it
    (killed / "x").mkdir(parents=True)
    with pytest.raises(Refused, match="d.partial-0123abcd is what an interrupted run left of d"):
        with staged_dir(final, False, Refused):
            pytest.fail("a partial folder was reused")
    assert killed.exists() and not final.exists()  # a refusal changes nothing
    with staged_dir(final, True, Refused) as partial:
        assert not killed.exists() and partial != killed
        (partial / "new").touch()
    assert [p.name for p in final.iterdir()] == ["new"] and leftovers(final) == []


def test_an_existing_folder_is_refused_or_replaced_only_on_publishing(tmp_path) -> None:
    final = tmp_path / "d"
    (final / "old").mkdir(parents=True)
    with pytest.raises(Refused, match="exists already: pass --overwrite"):
        with staged_dir(final, False, Refused):
            pytest.fail("an existing folder was written into")
    with pytest.raises(RuntimeError), staged_dir(final, True, Refused):
        raise RuntimeError("the new one fails")
    assert (final / "old").exists()  # the failed overwrite kept the old one
    with staged_dir(final, True, Refused) as partial:
        (partial / "new").touch()
        assert (final / "old").exists()
    assert [p.name for p in final.iterdir()] == ["new"]


def test_an_empty_folder_of_the_name_is_no_obstacle(tmp_path) -> None:
    final = tmp_path / "d"
    final.mkdir()
    with staged_dir(final, False, Refused) as partial:
        (partial / "a").touch()
    assert [p.name for p in final.iterdir()] == ["a"] and leftovers(final) == []


def test_a_new_dataset_dir_has_a_folder_per_camera_and_refuses_with_a_dataset_error(
    tmp_path,
) -> None:
    root = tmp_path / "d"
    with new_dataset_dir(root) as staging:
        assert sorted(p.name for p in staging.iterdir()) == ["eye_in_hand", "eye_to_hand"]
    with pytest.raises(DatasetError, match="exists already"), new_dataset_dir(root):
        pass
