"""ROS map_server PGM + YAML codec: round trips, map_server's reading rules, bad input."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from protocol.mapfile import (
    FREE,
    OCCUPIED,
    PGM_FREE,
    PGM_OCCUPIED,
    PGM_UNKNOWN,
    UNKNOWN,
    MapFileError,
    MapMetadata,
    decode_map,
    decode_pgm,
    decode_yaml,
    encode_map,
    encode_pgm,
    encode_yaml,
)

cells_strategy = hnp.arrays(
    np.int8,
    st.tuples(st.integers(1, 12), st.integers(1, 12)),
    elements=st.sampled_from([UNKNOWN, FREE, OCCUPIED]),
)


@given(cells_strategy)
@settings(max_examples=60, deadline=None)
def test_cells_round_trip_keeps_every_class(cells: np.ndarray) -> None:
    pgm, text = encode_map(cells, 0.05, -3.2, 1.5, "m.pgm")
    back = decode_map(pgm, decode_yaml(text))
    np.testing.assert_array_equal(back, cells)


def test_pgm_row_zero_is_the_top_and_uses_map_saver_values() -> None:
    cells = np.array([[FREE, OCCUPIED], [UNKNOWN, UNKNOWN]], dtype=np.int8)  # row 0 = bottom
    pixels, maxval = decode_pgm(encode_pgm(cells))
    assert maxval == 255
    assert pixels.tolist() == [[PGM_UNKNOWN, PGM_UNKNOWN], [PGM_FREE, PGM_OCCUPIED]]


def test_yaml_round_trip_and_defaults() -> None:
    meta = MapMetadata(image="a b.pgm", resolution_m=0.025, origin=(-12.5, 3.0, 0.0))
    assert decode_yaml(encode_yaml(meta)) == meta
    text = "image: x.pgm  # comment\nresolution: 0.1\norigin: [1, 2, 0.0]\n"
    got = decode_yaml(text)
    assert (got.free_thresh, got.occupied_thresh, got.mode, got.negate) == (
        0.196,
        0.65,
        "trinary",
        False,
    )
    assert decode_yaml('image: "q.pgm"\nresolution: 1\norigin: [0,0,0]\nnegate: 1\n').negate


def test_205_reads_unknown_with_default_free_thresh_but_free_with_025() -> None:
    pgm = b"P5\n1 1\n255\n" + bytes([PGM_UNKNOWN])
    meta = MapMetadata(image="x", resolution_m=1.0, origin=(0.0, 0.0, 0.0))
    assert decode_map(pgm, meta)[0, 0] == UNKNOWN
    loose = MapMetadata(image="x", resolution_m=1.0, origin=(0.0, 0.0, 0.0), free_thresh=0.25)
    assert decode_map(pgm, loose)[0, 0] == FREE


def test_ascii_pgm_negate_and_scale_mode() -> None:
    pgm = b"P2\n# made by hand\n3 1\n100\n0 50 100\n"
    meta = MapMetadata(image="x", resolution_m=1.0, origin=(0.0, 0.0, 0.0))
    assert decode_map(pgm, meta).tolist() == [[OCCUPIED, UNKNOWN, FREE]]
    neg = MapMetadata(image="x", resolution_m=1.0, origin=(0.0, 0.0, 0.0), negate=True)
    assert decode_map(pgm, neg).tolist() == [[FREE, UNKNOWN, OCCUPIED]]
    scale = MapMetadata(image="x", resolution_m=1.0, origin=(0.0, 0.0, 0.0), mode="scale")
    mid = decode_map(pgm, scale)[0, 1]
    assert 0 < mid < 100


def test_sixteen_bit_pgm() -> None:
    pgm = b"P5 2 1 65535\n" + np.array([0, 65535], dtype=">u2").tobytes()
    meta = MapMetadata(image="x", resolution_m=1.0, origin=(0.0, 0.0, 0.0))
    assert decode_map(pgm, meta).tolist() == [[OCCUPIED, FREE]]


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"P6\n1 1\n255\n\x00",
        b"P5\n2 2\n255\n\x00",
        b"P5\n2 x\n255\n\x00\x00\x00\x00",
        b"P5\n0 2\n255\n",
        b"P5\n1 1\n70000\n\x00",
        b"P2\n2 1\n10\n3 11\n",
        b"P2\n2 1\n10\n3\n",
        b"P2\n2 1\n10\n3 q\n",
    ],
)
def test_bad_pgm_raises_map_file_error(data: bytes) -> None:
    with pytest.raises(MapFileError):
        decode_pgm(data)


@pytest.mark.parametrize(
    "text",
    [
        "",
        "resolution: 0.05\norigin: [0, 0, 0]\n",
        "image: m.pgm\norigin: [0, 0, 0]\n",
        "image: m.pgm\nresolution: 0.05\n",
        "image: m.pgm\nresolution: -1\norigin: [0, 0, 0]\n",
        "image: m.pgm\nresolution: abc\norigin: [0, 0, 0]\n",
        "image: m.pgm\nresolution: 0.05\norigin: [0, 0]\n",
        "image: m.pgm\nresolution: 0.05\norigin: 0, 0, 0\n",
        "image: m.pgm\nresolution: 0.05\norigin: [0, 0, nan]\n",
        "image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nmode: fancy\n",
        "image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 2\n",
        "image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nfree_thresh: 0.9\n",
        "image: m.pgm\nimage: n.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n",
        "just some words\n",
    ],
)
def test_bad_yaml_raises_map_file_error(text: str) -> None:
    with pytest.raises(MapFileError):
        decode_yaml(text)


@given(st.binary(max_size=200))
@settings(max_examples=200, deadline=None)
def test_decode_pgm_fuzz_never_raises_anything_else(data: bytes) -> None:
    with contextlib.suppress(MapFileError):
        decode_pgm(b"P5" + data)


@given(st.text(max_size=200))
@settings(max_examples=200, deadline=None)
def test_decode_yaml_fuzz_never_raises_anything_else(text: str) -> None:
    with contextlib.suppress(MapFileError):
        decode_yaml(text)
