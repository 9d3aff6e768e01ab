"""The stream parser: resynchronisation, wrap-around, gaps, reboots, and fuzzing."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.encoder.parser import DecodedSample, StreamParser
from drivers.encoder.protocol import STATUS_BOOT, STATUS_COUNTS_RESET, Reply, Sample, encode_reply, encode_sample

U32 = 1 << 32


def samples_of(parser: StreamParser, data: bytes) -> list[DecodedSample]:
    return [m for m in parser.feed(data) if isinstance(m, DecodedSample)]


def line(seq: int, left: int, right: int, status: int = 0, time_us: int | None = None) -> bytes:
    t = seq * 10_000 if time_us is None else time_us
    return encode_sample(Sample(seq % U32, t % U32, left, right, status))


def test_lines_split_at_every_byte_boundary_decode_the_same() -> None:
    stream = b"".join(line(i, 100 * i, -7 * i) for i in range(5)) + encode_reply(Reply(True, "PING", 1))
    parser = StreamParser()
    out = []
    for i in range(len(stream)):
        out += parser.feed(stream[i : i + 1])
    assert [m.seq for m in out if isinstance(m, DecodedSample)] == [0, 1, 2, 3, 4]
    assert out[-1] == Reply(True, "PING", 1)
    assert parser.stats.bad_lines == 0 and parser.stats.bytes_in == len(stream)


def test_counts_extend_across_32_bit_wrap_in_both_directions() -> None:
    parser = StreamParser()
    true_left = [2**31 - 5 + 3 * i for i in range(6)]  # crosses +2^31 (signed wrap)
    true_right = [-(2**31) + 4 - 3 * i for i in range(6)]  # crosses -2^31
    got = samples_of(parser, b"".join(line(i, l, r) for i, (l, r) in enumerate(zip(true_left, true_right))))
    assert [s.left - got[0].left for s in got] == [l - true_left[0] for l in true_left]
    assert [s.right - got[0].right for s in got] == [r - true_right[0] for r in true_right]


def test_seq_and_time_extend_across_wrap() -> None:
    parser = StreamParser()
    seqs = [U32 - 2, U32 - 1, U32, U32 + 1]
    got = samples_of(parser, b"".join(line(s, 0, 0, time_us=U32 - 15_000 + 10_000 * k) for k, s in enumerate(seqs)))
    assert [s.seq for s in got] == [U32 - 2, U32 - 1, U32, U32 + 1]
    assert [b.time_us - a.time_us for a, b in zip(got, got[1:])] == [10_000] * 3
    assert parser.stats.seq_gaps == 0


def test_sequence_gap_is_counted_and_counts_recover_across_it() -> None:
    parser = StreamParser()
    got = samples_of(parser, line(10, 1000, 2000) + line(11, 1100, 2100) + line(50, 99_000, -5_000))
    assert got[-1].missed_before == 38
    assert parser.stats.seq_gaps == 1 and parser.stats.missed_samples == 38
    assert (got[-1].left, got[-1].right) == (99_000, -5_000)  # cumulative: the motion in the gap is kept


def test_reboot_and_count_reset_keep_host_counts_continuous() -> None:
    parser = StreamParser()
    got = samples_of(
        parser,
        line(0, 0, 0, STATUS_BOOT)
        + line(1, 500, 400)
        + line(2, 7, 3, STATUS_COUNTS_RESET)
        + line(0, 10, 20, STATUS_BOOT, time_us=0)
        + line(1, 30, 40, time_us=10_000),
    )
    assert [(s.left, s.right) for s in got] == [(0, 0), (500, 400), (507, 403), (517, 423), (537, 443)]
    assert [s.epoch for s in got] == [0, 0, 0, 1, 1]
    assert [s.seq for s in got] == [0, 1, 2, 3, 4]
    assert parser.stats.boots == 2 and parser.stats.count_rebases == 2


def test_duplicate_and_out_of_order_samples_are_dropped_and_reported() -> None:
    parser = StreamParser()
    got = samples_of(parser, line(5, 1, 1) + line(5, 1, 1) + line(3, 9, 9) + line(6, 2, 2))
    assert [s.seq for s in got] == [5, 6]
    assert parser.stats.duplicates == 1 and parser.stats.errors["out_of_order"] == 1
    assert "out_of_order" in parser.stats.last_error


def test_garbage_and_noise_are_counted_with_a_readable_last_error() -> None:
    parser = StreamParser()
    good = line(1, 2, 3)
    corrupt = good.replace(b"00000002", b"00000003")
    got = samples_of(parser, b"\x00\xffnoise\r\n" + corrupt + good + b"$E,0001" + good + b"$E," + b"9" * 200 + b"\n" + line(2, 3, 4))
    assert [s.seq for s in got] == [1, 2]
    assert parser.stats.errors == {"no_start": 1, "bad_checksum": 1, "truncated": 1, "too_long": 1}
    assert parser.stats.last_error.startswith("too_long") and "baud rate" in parser.stats.last_error
    assert "4 bad lines" in parser.stats.summary()


# -- property tests ---------------------------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600), st.lists(st.integers(1, 64), max_size=20))
def test_random_bytes_never_raise(data: bytes, cuts: list[int]) -> None:
    parser = StreamParser()
    pos = 0
    for n in cuts + [len(data)]:
        parser.feed(data[pos : pos + n])
        pos += n
    assert parser.stats.bytes_in == len(data)
    assert parser.stats.samples + parser.stats.duplicates <= parser.stats.lines_ok


def mutate(valid: bytes, data: st.DataObject) -> bytes:
    """A single-byte substitution, deletion or insertion in a valid line, or random bytes."""
    how = data.draw(st.sampled_from(["sub", "del", "ins", "random", "cut"]))
    i = data.draw(st.integers(0, len(valid) - 1))
    b = data.draw(st.integers(0, 255))
    if how == "sub":
        return valid[:i] + bytes([b]) + valid[i + 1 :] if valid[i] != b else valid[:i] + valid[i + 1 :]
    if how == "del":
        return valid[:i] + valid[i + 1 :]
    if how == "ins":
        return valid[:i] + bytes([b]) + valid[i:]
    if how == "cut":
        return valid[:i]
    return data.draw(st.binary(max_size=120))


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_valid_line_after_garbage_and_a_newline_is_never_lost(data: st.DataObject) -> None:
    """Stream = (garbage, b"\\n", valid line) repeated; garbage is random bytes or a damaged line.

    "Follows garbage" means: starts right after a newline byte. Every such valid line must come out,
    in order, whatever the garbage and however the stream is cut into reads.
    """
    n = data.draw(st.integers(1, 8))
    start = data.draw(st.integers(0, U32 - 1))
    expected = [Sample((start + k) % U32, (k * 10_000) % U32, k * 17 - 50, -k * 23, 0) for k in range(n)]
    stream = b""
    for s in expected:
        valid = encode_sample(s)
        garbage = mutate(valid, data) if data.draw(st.booleans()) else data.draw(st.binary(max_size=200))
        stream += garbage + b"\n" + valid
    parser = StreamParser()
    out = []
    pos = 0
    while pos < len(stream):
        n_read = data.draw(st.integers(1, 97))
        out += parser.feed(stream[pos : pos + n_read])
        pos += n_read
    wires = [m.wire for m in out if isinstance(m, DecodedSample)]
    assert [w for w in wires if w in expected] == expected
    assert parser.stats.bytes_in == len(stream)
