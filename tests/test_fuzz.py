"""Fuzzing: a short libFuzzer run of the firmware's protocol path (the long campaign is `host fuzz --runs N`),
and property tests of the Python decoder that the host uses on the same byte stream."""

from __future__ import annotations

import dataclasses

from hypothesis import given, settings
from hypothesis import strategies as st

from host import framing
from host import protocol_messages as pm
from host.fuzz import CORPUS, run, seed_inputs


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


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=600), st.lists(st.integers(1, 64), min_size=1, max_size=20))
def test_deframer_survives_any_bytes_and_recovers(noise, cuts):
    d = framing.Deframer()
    pos, k = 0, 0
    while pos < len(noise):  # arbitrary chunking, as a serial read returns it
        step = cuts[k % len(cuts)]
        for f in d.feed(noise[pos:pos + step]):
            assert framing.crc16(bytes([f.type, f.seq]) + f.payload) is not None
        pos += step
        k += 1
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
