"""The public figure helpers write PNGs of the documented size and check their input."""

import struct

import numpy as np
import pytest

from seqpgm.errors import InputError
from seqpgm.mrf import LowerLinearEnvelope, save_boards, save_envelopes


def _png_size(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])  # IHDR width, height


def test_save_boards_writes_one_png_with_a_panel_per_image(tmp_path):
    labels = np.eye(8, dtype=np.int8)
    evidence = np.linspace(-1.0, 1.0, 64).reshape(8, 8)
    path = save_boards(
        tmp_path / "boards.png", [("truth", labels), ("evidence", evidence)], title="t"
    )
    assert path == tmp_path / "boards.png"
    assert _png_size(path) == (640, 340)  # 3.2 × 3.4 inches per panel at 100 dpi
    assert sorted(p.name for p in tmp_path.iterdir()) == ["boards.png"]  # no temporary left
    one = save_boards(str(tmp_path / "one.png"), [("only", labels)])
    assert _png_size(one) == (320, 340)


def test_save_envelopes_writes_a_png(tmp_path):
    envelopes = [
        ("tangents", LowerLinearEnvelope.tangents(3.0, 4)),
        ("flat", LowerLinearEnvelope([0.0], [1.0])),
    ]
    path = save_envelopes(tmp_path / "env.png", envelopes, np.array([0.1, 0.5, 0.9]), "title")
    assert _png_size(path) == (840, 340)
    assert _png_size(save_envelopes(tmp_path / "bare.png", envelopes[:1])) == (420, 340)


@pytest.mark.parametrize(
    ("panels", "message"),
    [
        ([], "panels is empty"),
        ([("flat", np.zeros(4))], r"panels\[0\] \('flat'\) must be a non-empty 2-D array"),
        ([("ok", np.zeros((2, 2))), ("text", np.array([["a"]]))], r"panels\[1\]"),
        ([("nan", np.full((2, 2), np.nan))], "non-finite"),
        ([np.zeros((2, 2))], r"panels\[0\] must be a pair \(caption, image\)"),
    ],
)
def test_save_boards_rejects_bad_panels(tmp_path, panels, message):
    with pytest.raises(InputError, match=message):
        save_boards(tmp_path / "x.png", panels)
    assert not (tmp_path / "x.png").exists()


@pytest.mark.parametrize(
    ("envelopes", "values", "message"),
    [
        ([], None, "envelopes is empty"),
        ([("a", "not an envelope")], None, r"envelopes\[0\] must be a pair"),
        ([("a", LowerLinearEnvelope([1.0], [0.0]))], np.zeros((2, 2)), "clique_values"),
        ([("a", LowerLinearEnvelope([1.0], [0.0]))], [0.5, np.inf], "clique_values"),
    ],
)
def test_save_envelopes_rejects_bad_input(tmp_path, envelopes, values, message):
    with pytest.raises(InputError, match=message):
        save_envelopes(tmp_path / "x.png", envelopes, values)
