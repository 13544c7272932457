"""Joining STATUSTEXT chunks the way PX4 sends them (STATUSTEXT.hpp)."""

from __future__ import annotations

from services.px4_bridge.mavlink.statustext import StatusTextJoiner

SRC = (1, 1)


def px4_chunks(text: str, text_id: int) -> list[tuple[str, int, int]]:
    """(chunk, id, chunk_seq) as PX4 emits them: 50-char chunks, no terminator on a full one."""
    out, seq = [], 0
    while text:
        chunk, text = text[:50], text[50:]
        out.append((chunk, text_id, seq))
        seq += 1
        if len(chunk) < 50:
            break
    return out


def feed(j: StatusTextJoiner, text: str, text_id: int, now: float = 0.0, severity: int = 2):
    done = []
    for chunk, tid, seq in px4_chunks(text, text_id):
        done += j.add(SRC, severity, chunk, tid, seq, now)
    return done


def test_short_text_is_complete_at_once_even_with_id_zero():
    j = StatusTextJoiner()
    done = feed(j, "Armed by external command", 0)
    assert [d.text for d in done] == ["Armed by external command"]


def test_long_text_is_joined_from_its_chunks():
    j = StatusTextJoiner()
    text = "Arming denied: Resolve system health failures first, then check the estimator and sensors"
    assert len(text) > 50
    done = feed(j, text, 7)
    assert len(done) == 1 and done[0].text == text and done[0].chunks == 2 and not done[0].incomplete


def test_text_of_exactly_50_chars_completes_on_the_next_text_or_after_the_hold():
    j = StatusTextJoiner(hold_s=0.3)
    fifty = "x" * 50
    assert feed(j, fifty, 3, now=1.0) == []
    assert j.poll(1.1) == []
    done = j.poll(1.31)
    assert [d.text for d in done] == [fifty]
    # or completed early by the next text
    assert feed(j, "y" * 100, 4, now=2.0) == []
    done = feed(j, "short", 5, now=2.01)
    assert [d.text for d in done] == ["y" * 100, "short"]


def test_a_missing_chunk_is_marked_not_dropped_silently():
    j = StatusTextJoiner()
    assert j.add(SRC, 4, "a" * 50, 9, 0, 0.0) == []
    done = j.add(SRC, 4, "end", 9, 2, 0.0)
    assert len(done) == 1 and done[0].incomplete and done[0].text == "a" * 50 + "[...]" + "end"


def test_senders_are_joined_separately():
    j = StatusTextJoiner()
    assert j.add((1, 1), 4, "a" * 50, 1, 0, 0.0) == []
    assert [d.text for d in j.add((1, 100), 6, "camera ok", 1, 0, 0.0)] == ["camera ok"]
    assert [d.text for d in j.add((1, 1), 4, "b", 1, 1, 0.0)] == ["a" * 50 + "b"]


def test_severity_is_the_most_severe_chunk_and_nul_padding_is_stripped():
    j = StatusTextJoiner()
    done = j.add(SRC, 3, "abc\x00\x00\x00", 2, 0, 0.0)
    assert done[0].text == "abc" and done[0].severity == 3


def test_pending_counts_texts_waiting_for_more_chunks():
    j = StatusTextJoiner(hold_s=0.3)
    assert j.pending == 0
    assert feed(j, "x" * 50, 3, now=0.0) == []  # a full chunk: more may follow
    assert j.pending == 1
    assert [d.text for d in j.poll(0.5)] == ["x" * 50]
    assert j.pending == 0
