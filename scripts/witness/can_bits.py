#!/usr/bin/env python3
"""An independent count of the bits a classic CAN base-format data frame takes on the wire.

    can_bits.py vectors           the known vectors of rig/src/experiment/wire.rs, as Rust tuples
    can_bits.py frame ID#HEX      one frame (cansend's notation, e.g. 123#DEADBEEF)
    can_bits.py random N [SEED]   N random frames, one "ID#HEX bits" line each (for other tools)
    can_bits.py worst             the exact worst case of every length 0..8 (needs numpy)

Written from the frame format of ISO 11898-1 (Bosch CAN 2.0 part A), not from the rig's code:
the unstuffed bit sequence is built as a list -- SOF (0), the 11 identifier bits MSB first, RTR
(0), IDE (0), r0 (0), the 4 DLC bits, the data bytes MSB first -- its CRC-15 computed bit by bit
with the standard's shift-register pseudo-code (polynomial 0x4599, initial value 0) and its 15
bits appended; then the stuffing is applied literally, bit by bit: after five consecutive equal
bits a complementary bit is inserted, and that inserted bit starts the next run (so a stuff bit
may also follow the last CRC bit). The frame's length is the stuffed length of SOF..CRC plus the
unstuffed tail: CRC delimiter, ACK slot, ACK delimiter (3), EOF (7) and the intermission (3).
That is can-utils' `can_frame_length(..., CFL_EXACT)` convention, IFS included.

`worst` is a dynamic programme over every frame of a length: its state is the CRC register (15
bits) and the stuffing state (the last bit on the wire, the length of its run), its value the
most stuff bits any choice of identifier and data bits reaching that state has; the CRC bits at
the end are fixed by the register, so the programme is exact. It prints, per length, the most
bits on the wire, the bound 55 + 10n (Davis et al. 2007) and one frame reaching the maximum,
rebuilt by walking the programme's choices back and counted again by the plain code above.

Regenerate the vectors of the Rust tests (rig/src/experiment/wire.rs, `WITNESS` and `WORST`) with

    python3 scripts/witness/can_bits.py vectors
    $(bash scripts/pyenv.sh | tail -n1) scripts/witness/can_bits.py worst
"""
import random
import sys

CRC15_POLY = 0x4599  # x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1

# Frames whose counts are pinned in the Rust tests: (id, payload).
VECTORS = [
    (0x000, b""),
    (0x7FF, b""),
    (0x100, bytes(8)),
    (0x7FF, b"\xff" * 8),
    (0x123, bytes([0x11, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77, 0x88])),
    (0x555, b"\xaa" * 8),
    (0x101, bytes([0x01, 0x02, 0x03])),
    (0x0F0, bytes([0x0F, 0xF0, 0x00, 0xFF])),
    (0x120, bytes([0xDE, 0xAD, 0xBE, 0xEF, 0x00, 0x01])),
    (0x3C3, bytes([0x5A])),
]


def crc15_bits(bits):
    """CRC-15/CAN of a bit list, as the standard's pseudo-code: CRC_NXT = NXTBIT xor CRC_RG(14);
    shift left; if CRC_NXT, CRC_RG ^= 0x4599."""
    reg = 0
    for b in bits:
        nxt = b ^ ((reg >> 14) & 1)
        reg = (reg << 1) & 0x7FFF
        if nxt:
            reg ^= CRC15_POLY
    return reg


def msb_bits(value, width):
    return [(value >> (width - 1 - k)) & 1 for k in range(width)]


def unstuffed(can_id, payload):
    """SOF .. data field, then the CRC: the stuffed part of the frame, before stuffing."""
    n = len(payload)
    bits = [0] + msb_bits(can_id & 0x7FF, 11) + [0, 0, 0] + msb_bits(n, 4)
    for byte in payload:
        bits += msb_bits(byte, 8)
    crc = crc15_bits(bits)
    return bits + msb_bits(crc, 15), crc


def stuff(bits):
    """The bits as sent: after five equal bits, one complementary bit, which counts itself."""
    out = []
    run_value, run = None, 0
    for b in bits:
        out.append(b)
        if b == run_value:
            run += 1
        else:
            run_value, run = b, 1
        if run == 5:
            out.append(1 - b)
            run_value, run = 1 - b, 1
    return out


def frame_bits(can_id, payload):
    """(bits on the wire including the 3-bit intermission, stuff bits, CRC-15)."""
    raw, crc = unstuffed(can_id, payload)
    sent = stuff(raw)
    tail = 3 + 7 + 3  # CRC delimiter, ACK slot, ACK delimiter; EOF; intermission
    return len(sent) + tail, len(sent) - len(raw), crc


def rust_tuple(can_id, payload, bits, crc):
    data = ", ".join(f"0x{b:02X}" for b in payload)
    return f"    (0x{can_id:03X}, &[{data}], 0x{crc:04X}, {bits}),"


def cmd_vectors():
    assert crc15_bits([int(c) for byte in b"123456789" for c in f"{byte:08b}"]) == 0x059E
    print("// (id, payload, CRC-15, bits incl. IFS) from scripts/witness/can_bits.py vectors")
    for can_id, payload in VECTORS:
        bits, _, crc = frame_bits(can_id, payload)
        print(rust_tuple(can_id, payload, bits, crc))


def parse_frame(text):
    ident, _, hexdata = text.partition("#")
    return int(ident, 16), bytes.fromhex(hexdata)


def cmd_frame(text):
    can_id, payload = parse_frame(text)
    bits, stuffed, crc = frame_bits(can_id, payload)
    print(f"{can_id:03X}#{payload.hex().upper()} bits={bits} stuff={stuffed} crc=0x{crc:04X}")


def cmd_random(count, seed):
    rng = random.Random(seed)
    for _ in range(count):
        can_id = rng.randrange(0x800)
        payload = bytes(rng.randrange(256) for _ in range(rng.randrange(9)))
        bits, _, _ = frame_bits(can_id, payload)
        print(f"{can_id:03X}#{payload.hex().upper()} {bits}")


def cmd_worst():
    import numpy as np

    regs = np.arange(1 << 15, dtype=np.int64)
    # The CRC register after one more bit b, for every register value: a permutation of 0..2^15.
    step = []
    for b in (0, 1):
        nxt = ((regs >> 14) & 1) ^ b
        step.append((((regs << 1) & 0x7FFF) ^ np.where(nxt == 1, CRC15_POLY, 0)).astype(np.int64))
    inverse = []
    for b in (0, 1):
        inv = np.empty_like(step[b])
        inv[step[b]] = regs
        inverse.append(inv)

    # Stuffing state: s = 4 * last_bit + (run_length - 1), run length 1..4 (5 is stuffed away).
    def advance(s, b):
        v, c = divmod(s, 4)
        c = c + 2 if b == v else 1
        if c == 5:
            return 4 * (1 - b), 1
        return 4 * b + (c - 1), 0

    print("// (payload length, most bits incl. IFS, id, payload) from can_bits.py worst")
    for n in range(9):
        # Bits after SOF: None = free, 0/1 = fixed.
        pattern = [None] * 11 + [0, 0, 0] + msb_bits(n, 4) + [None] * (8 * n)
        val = np.full((8, 1 << 15), -1, dtype=np.int16)
        val[0, 0] = 0  # after SOF: last bit 0, run 1, register 0
        choices = np.zeros((len(pattern), 8, 1 << 15), dtype=np.uint8)
        for k, fixed in enumerate(pattern):
            new = np.full_like(val, -1)
            for s in range(8):
                here = val[s]
                if not (here >= 0).any():
                    continue
                for b in (0, 1) if fixed is None else (fixed,):
                    s2, inc = advance(s, b)
                    cand = np.full(1 << 15, -1, dtype=np.int16)
                    cand[step[b]] = np.where(here >= 0, here + inc, -1)
                    better = cand > new[s2]
                    new[s2][better] = cand[better]
                    choices[k, s2][better] = 2 * s + b
            val = new
        # The CRC bits: fixed by the register, stuffed like the rest.
        best = (-1, None, None)
        for s in range(8):
            v, c = divmod(s, 4)
            v = np.full(1 << 15, v)
            c = np.full(1 << 15, c + 1)
            extra = np.zeros(1 << 15, dtype=np.int16)
            for j in range(14, -1, -1):
                b = (regs >> j) & 1
                c = np.where(b == v, c + 1, 1)
                v = b.copy()
                hit = c == 5
                extra += hit
                v = np.where(hit, 1 - b, v)
                c = np.where(hit, 1, c)
            total = np.where(val[s] >= 0, val[s] + extra, -1)
            r = int(np.argmax(total))
            if total[r] > best[0]:
                best = (int(total[r]), s, r)
        stuffed, s, r = best
        bits = []
        for k in range(len(pattern) - 1, -1, -1):
            code = int(choices[k, s, r])
            s, b = divmod(code, 2)
            bits.append(b)
            r = int(inverse[b][r])
        assert (s, r) == (0, 0)
        bits.reverse()
        can_id = int("".join(map(str, bits[:11])), 2)
        payload = bytes(int("".join(map(str, bits[18 + 8 * i : 26 + 8 * i])), 2) for i in range(n))
        total, again, _ = frame_bits(can_id, payload)
        assert again == stuffed, (n, again, stuffed)
        data = ", ".join(f"0x{b:02X}" for b in payload)
        print(f"    ({n}, {total}, 0x{can_id:03X}, &[{data}]), // bound {55 + 10 * n}")


def main(argv):
    if len(argv) >= 1 and argv[0] == "vectors":
        cmd_vectors()
    elif len(argv) == 2 and argv[0] == "frame":
        cmd_frame(argv[1])
    elif len(argv) in (2, 3) and argv[0] == "random":
        cmd_random(int(argv[1]), int(argv[2]) if len(argv) == 3 else 1)
    elif argv == ["worst"]:
        cmd_worst()
    else:
        print(__doc__, file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
