"""The revisions' file form: the joined document text, reading a history back, bad entries."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from server.errors import RevisionError
from server.maps.revision_file import (
    DocumentText,
    Revision,
    check_new,
    read_history,
    revision_to_json,
    write_bad,
)
from server.maps.revision_shapes import CellValue, make_rect, make_stroke

A = Revision(1, "ann", 10, (make_rect(0, 0, 1, 1, CellValue.KEEPOUT),), "bay")
B = Revision(
    2, "bob", 20, (make_stroke([(0, 0), (1, 1)], 0.2, CellValue.FREE),), active=False, reverted_by="cy"
)


def test_document_text_is_json_dumps_of_the_whole_document_and_reuses_unchanged_revisions() -> None:
    doc = DocumentText()
    text = doc.text([A, B], 5, [1], [2])
    whole = {
        "format": 1,
        "version": 5,
        "undo": [1],
        "redo": [2],
        "revisions": [revision_to_json(A), revision_to_json(B)],
    }
    assert text == json.dumps(whole, separators=(",", ":"))
    b2 = Revision(2, "bob", 20, B.shapes, active=True)
    again = json.loads(doc.text([A, b2], 6, [1, 2], []))
    assert again["revisions"][1]["active"] is True and again["version"] == 6


def test_read_history_round_trip_and_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "revisions.json"
    empty = read_history(path)
    assert empty.revisions == [] and empty.error is None and empty.version == 0
    path.write_text(DocumentText().text([A, B], 7, [1], [2, 9]))
    got = read_history(path)
    assert got.revisions == [A, B] and got.version == 7 and got.undo == [1] and got.redo == [2]
    assert got.bad == [] and got.error is None


def test_out_of_order_ids_are_bad_entries_and_write_bad_keeps_them(tmp_path: Path) -> None:
    path = tmp_path / "revisions.json"
    path.write_text(DocumentText().text([B, A], 1, [], []))
    got = read_history(path)
    assert got.revisions == [B] and [e["id"] for e, _ in got.bad] == [1]
    aside = write_bad(path, got.bad)
    assert aside.name.startswith("revisions.json.bad-")
    assert json.loads(aside.read_text())["bad"][0]["error"].startswith("revision id 1")


def test_check_new_names_the_broken_rule() -> None:
    rect = make_rect(0, 0, 1, 1, CellValue.OCCUPIED)
    assert check_new("  ann ", [rect], "") == ("ann", 2, 1.0)
    for args, reason in (
        (("ann", [], ""), "1..256 shapes"),
        ((" ", [rect], ""), "author"),
        (("ann", [rect], "x" * 201), "note"),
        (("ann", [make_rect(0, 0, 150, 150, CellValue.FREE)] * 2, ""), "45000 m²"),
    ):
        with pytest.raises(RevisionError, match=reason):
            check_new(*args)
