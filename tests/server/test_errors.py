"""``server/errors.py``: the drawn error tree is the real one, rooted at ``ServerError``."""

from __future__ import annotations

from tests.errors_tree import check_tree


def test_the_docstring_tree_matches_the_classes() -> None:
    assert check_tree("server", {"SettingsError"}) == "ServerError"


def test_a_bad_client_message_raises_the_renamed_error_with_its_reason() -> None:
    from server.errors import ClientMessageError, ServerError
    from server.stream import protocol as p

    try:
        p.parse_client('{"type": "Drive", "seq": 1}')
    except ClientMessageError as exc:
        assert isinstance(exc, ServerError) and isinstance(exc, ValueError)
        assert (exc.reason, exc.msg_type, exc.seq) == ("missing field 'deadman'", "Drive", 1)
    else:
        raise AssertionError("a Drive without its fields was accepted")
    assert not hasattr(p, "ProtocolError")  # one ProtocolError only: the drivers'
