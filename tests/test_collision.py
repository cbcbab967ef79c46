"""A crafted hash collision cannot make a build serve a stale module.

XXH3 is fast, not collision-resistant: two headers with equal XXH3-64 and
XXH3-128 are built here from its structure. For inputs over 240 bytes,
XXH3 adds, per 64-byte stripe and 8-byte lane, the raw lane to one
accumulator and lo32(k) * hi32(k) to another, k being the lane XOR the
secret's bytes at 8 * stripe + 8 * lane. Where the lane's low half equals
the secret's bytes, k's low half is 0 and the product is 0 whatever the
high half holds; so +1 to a high byte of such a lane in one stripe, and
-1 to the same byte of the same lane in a later stripe of the block,
leave every accumulator as it was. The two windows of the default secret
used (lane 6 of stripes 0 and 9) can be written as UTF-8 in a comment.

The +1 turns the newline that ends a comment into a vertical tab, so a
``#define`` joins the comment: the headers mean different things. The
cache decides by BLAKE3, so swapping one for the other recompiles.
"""
from __future__ import annotations

from pathlib import Path

import blake3
import xxhash

from support import cli, cli_json, write

# the default secret's bytes at offsets 48 and 120 (xxhash.h, XXH3_kSecret)
SECRET_48 = bytes([0xb8, 0x08, 0x46, 0x74])
SECRET_120 = bytes([0xc8, 0x9f, 0x7e, 0xc9])
SHADER = '#version 450\n#include "h.glsl"\nlayout(location = 0) out vec4 o;\nvoid main() { o = vec4(V); }\n'


def colliding_headers() -> tuple[bytes, bytes]:
    """(one, two): ``two`` defines V as 2.0, ``one`` (its define inside a
    comment) as 1.0; equal XXH3-64 and XXH3-128, 2 bytes apart."""
    def pad(text: bytes, upto: int) -> bytes:
        return text + b"." * (upto - len(text))

    # byte 47 leads the UTF-8 sequence the secret's 0xb8 ends; byte 55 ends the first comment
    two = pad(b"// crafted: ", 47) + b"\xc2" + SECRET_48 + b"abc\n" + b"#define V 2.0\n"
    # bytes 624..631 are lane 6 of stripe 9; byte 628 ends the UTF-8 sequence 0xc9 starts
    two = pad(two + b"// ", 624) + SECRET_120 + b"\x80dec end\n"
    two += b"#ifndef V\n#define V 1.0\n#endif\n// " + b"." * 80 + b"\n"
    one = bytearray(two)
    one[55] += 1        # "\n" -> "\v": "#define V 2.0" is part of the comment
    one[631] -= 1       # "c" -> "b": lane 6 of stripe 9 takes the difference back
    return bytes(one), two


def test_the_pair_collides_in_xxh3_and_not_in_blake3() -> None:
    one, two = colliding_headers()
    assert one != two and len(one) == len(two) > 240
    one.decode("utf-8"), two.decode("utf-8")
    assert xxhash.xxh3_64_hexdigest(one) == xxhash.xxh3_64_hexdigest(two)
    assert xxhash.xxh3_128_hexdigest(one) == xxhash.xxh3_128_hexdigest(two)
    assert blake3.blake3(one).hexdigest() != blake3.blake3(two).hexdigest()


def _spv(folder: Path) -> bytes:
    return (folder / "a.frag.spv").read_bytes()


def test_swapping_a_colliding_header_recompiles(tmp_path: Path) -> None:
    one, two = colliding_headers()
    write(tmp_path, {"s/a.frag": SHADER, "s/h.glsl": one})
    cli("build", "s", "-o", "out", "--cache-dir", "cache", "-q", cwd=tmp_path, check_rc=0)
    (tmp_path / "s/h.glsl").write_bytes(two)
    doc = cli_json("s", "-o", "swapped", "--cache-dir", "cache", cwd=tmp_path, check_rc=0)
    assert doc["summary"]["compiled"] == 1 and doc["summary"]["cached"] == 0
    cli("build", "s", "-o", "clean", "--cache-dir", "empty", "-q", cwd=tmp_path, check_rc=0)
    assert _spv(tmp_path / "swapped") == _spv(tmp_path / "clean") != _spv(tmp_path / "out")


def test_the_key_is_blake3_of_its_inputs() -> None:
    """The key's hash is BLAKE3 (a collision in the source would need one in
    BLAKE3): the key is BLAKE3 over the length-prefixed header and the source."""
    import json

    from himalaya_shaderc.cache.key import FORMAT_VERSION, cache_key

    header = json.dumps({"format": FORMAT_VERSION, "identity": "e", "stage": "frag", "source_path": "a.frag",
                         "extra": {}}, sort_keys=True, separators=(",", ":")).encode()
    want = blake3.blake3(len(header).to_bytes(8, "little") + header + b"src").hexdigest()
    assert cache_key(identity="e", stage="frag", flags={}, source_path="a.frag", source=b"src") == want
