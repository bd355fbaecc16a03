"""Fuzzing: a short libFuzzer run of the firmware's protocol path (the long campaign is `host fuzz --runs N`),
and property tests of the Python decoder that the host uses on the same byte stream."""

from __future__ import annotations

import dataclasses

from cobs import cobs
from hypothesis import given, settings
from hypothesis import strategies as st

from host.protocol import framing
from host.protocol import messages as pm
from host.firmware.fuzz import CORPUS, run, seed_inputs


def test_short_fuzz_of_the_firmware_finds_nothing(tmp_path):
    result = run(runs=30_000, corpus=CORPUS, workdir=tmp_path, grow_corpus=False)
    assert not result.crashed, result.output_tail
    assert result.runs == 30_000


def test_seed_corpus_holds_a_valid_frame_of_every_host_message():
    seeds = seed_inputs()
    ids = set()
    for name, data in seeds.items():
        frames = framing.Deframer().feed(data[2:])
        assert frames, name
        ids |= {f.type for f in frames}
    assert ids == {cls.ID for cls in pm.MESSAGES.values() if cls.SENDER == "host"}


# line noise: raw bytes, and stretches that are valid COBS but whose last two bytes are no CRC of the rest
NOISE = st.lists(st.one_of(st.binary(max_size=64), st.binary(min_size=2, max_size=64).map(
    lambda b: cobs.encode(b) + b"\x00")), max_size=12).map(b"".join)


@settings(max_examples=400, deadline=None)
@given(NOISE, st.lists(st.integers(1, 64), min_size=1, max_size=20))
def test_deframer_survives_any_bytes_and_recovers(noise, cuts):
    d = framing.Deframer()
    pos, k, got = 0, 0, []
    while pos < len(noise):  # arbitrary chunking, as a serial read returns it
        step = cuts[k % len(cuts)]
        got += d.feed(noise[pos:pos + step])
        pos += step
        k += 1
    # whatever the chunking, each complete stretch between delimiters is a frame or counted as dropped (unless a
    # stretch outgrew the buffer, 2 x MAX_FRAME, which is dropped in pieces); a frame is only ever one that is
    # really in the bytes (random bytes pass COBS and the CRC about once in 65536 stretches)
    stretches = [c for c in noise.split(b"\x00")[:-1] if c]
    if max(map(len, noise.split(b"\x00"))) <= 2 * framing.MAX_FRAME:
        assert len(got) + d.bad_frames == len(stretches)
    for f in got:
        assert framing.encode(f.type, f.seq, f.payload)[:-1] in stretches
    good = framing.encode(pm.Hello.ID, 7, b"")
    frames = d.feed(b"\x00" + good)
    assert frames and frames[-1].type == pm.Hello.ID and frames[-1].seq == 7


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(sorted(pm.MESSAGES)), st.binary(max_size=pm.MAX_PAYLOAD + 8))
def test_every_message_decoder_accepts_or_rejects_cleanly(type_id, payload):
    cls = pm.MESSAGES[type_id]
    try:
        m = cls.unpack(payload)
    except pm.MessageError:
        return
    assert dataclasses.is_dataclass(m)
    assert cls.unpack(m.pack()) == m  # what it accepts, it can say again
