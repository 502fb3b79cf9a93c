"""Frame specs follow usdrecord's grammar; output patterns take #### and $F."""
import pytest

from sylva.io import framespec
from sylva.errors import InputError


@pytest.mark.parametrize("spec,frames", [
    ("7", [7.0]), ("1:4", [1.0, 2.0, 3.0, 4.0]), ("101:107x2,150", [101.0, 103.0, 105.0, 107.0, 150.0]),
    ("1:3,2:4", [1.0, 2.0, 3.0, 4.0]), ("4:1", [4.0, 3.0, 2.0, 1.0])])
def test_specs(spec, frames):
    assert framespec.parse_frames(spec) == frames


@pytest.mark.parametrize("spec", ["", "abc", "1:x", "1::3", ",", "1:10x0"])
def test_bad_specs_are_input_errors(spec):
    with pytest.raises(InputError, match="frame spec"):
        framespec.parse_frames(spec)


def test_patterns():
    assert framespec.expand("out/f.####.exr", 7) == "out/f.0007.exr"
    assert framespec.expand("out/f.$F4.exr", 12) == "out/f.0012.exr"
    assert framespec.expand("f.$F.exr", 3) == "f.3.exr"
    assert framespec.expand("f.##.exr", 101.5) == "f.101.5.exr"
    assert not framespec.has_frame_token("f.exr") and framespec.has_frame_token("f.$F2.exr")
