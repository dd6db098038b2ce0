"""Bounded pre-scans of the linked and offset-addressed recording formats (MDF, TDMS).

asammdf walks an MDF file's block links (``while addr: ... addr = block.next``) and
npTDMS trusts a TDMS file's counts: a link that points back along its own chain makes
asammdf loop forever, and a count far beyond the file makes either library allocate for
it. Before a file is handed to its library, its structure is walked here once, with every
step bounded by the file itself:

- each block or segment is visited once, so the walk ends after at most
  ``len(data) / 24`` blocks (MDF4) or ``len(data) / 28`` segments (TDMS);
- every link or offset must land inside the file, on a block header of the right kind;
- the links the libraries follow as chains or trees (next, first child, data) may not
  form a cycle;
- counts (records of a channel group, values of a TDMS channel, array dimensions,
  properties, scalers) must fit in the bytes the file holds, and compressed MDF4 blocks
  may inflate to at most the session cap (:func:`brakedist.data.layout.max_session_bytes`).

A file that passes may still be refused by its library (that error is one line too); one
that fails is refused here in one line that names what is wrong, never its content.
"""

from __future__ import annotations

import struct

from brakedist.data.layout import max_session_bytes
from brakedist.errors import InputError

_MDF = "not a readable .mf4/.mdf recording"
_TDMS = "not a readable .tdms recording"


def _refuse(what: str, name: str, fmt: str = _MDF) -> InputError:
    return InputError(f"{fmt} ({what})", name)


def scan_mdf(data: bytes, name: str) -> None:
    """Check an MDF file's block graph before asammdf follows it (MDF 2/3 or 4).

    Args:
        data: the file's bytes.
        name: how to name the file in errors.

    Raises:
        InputError: a link outside the file or onto no block, a cycle in the block
            chains, or a count the file cannot hold.
    """
    if len(data) < 64 + 24 or data[:3] not in (b"MDF", b"UnF"):
        return  # not an MDF file: asammdf's own refusal is the line
    try:
        major = int(data[8:9])
    except ValueError:
        return
    if major >= 4:
        _scan_mdf4(data, name)
    else:
        _scan_mdf3(data, name)


# ---- MDF4 ------------------------------------------------------------------------------

#: Per block type, the links (by index) that asammdf follows as chains or trees: next,
#: first child, data, composition, referenced conversions. The rest (names, comments,
#: units, sources, an inverse conversion, an array's or event's references to other
#: blocks) are checked to land on a block, but may point anywhere, back up included.
_MDF4_CHAIN_LINKS: dict[bytes, tuple[int, ...] | None] = {
    b"HD": (0, 1, 2, 3, 4),  # dg, fh, ch, at, ev firsts
    b"DG": (0, 1, 2),  # next, first cg, data
    b"CG": (0, 1, 4),  # next, first cn, first sr
    b"CN": (0, 1, 5),  # next, composition, signal data
    b"CA": (0,),  # composition
    b"SR": (0, 1),  # next, data
    b"AT": (0,),
    b"EV": (0,),
    b"FH": (0,),
    b"CH": (0, 1),  # next, first child
    b"HL": (0,),  # first dl
    b"DL": None,  # next and every data block
    b"LD": None,
}
_HEADER = struct.Struct("<4s4xQQ")  # id, block length, link count
_DZ = struct.Struct("<2sBBIQQ")  # original type, zip type, -, parameter, inflated, stored
_CG_DATA = struct.Struct("<QQHH4xII")  # record id, cycles, flags, -, data bytes, inval bytes
_CA_DATA = struct.Struct("<BBHIiI")  # type, storage, ndim, flags, offset base, inval base
_CG_VLSD = 1


def _scan_mdf4(data: bytes, name: str) -> None:
    size = len(data)
    blocks: dict[int, tuple[bytes, tuple[int, ...]]] = {}
    todo, inflated = [64], 0
    groups: list[tuple[int, int, int, int]] = []
    arrays: list[int] = []
    while todo:
        at = todo.pop()
        if at in blocks:
            continue
        if not 64 <= at <= size - _HEADER.size:
            raise _refuse("a block link points outside the file", name)
        bid, length, n_links = _HEADER.unpack_from(data, at)
        if bid[:2] != b"##" or n_links > (size - at) // 8:
            raise _refuse("a block link points at no block", name)
        if length < _HEADER.size + 8 * n_links or length > size - at:
            raise _refuse("a block's length runs past the end of the file", name)
        links = struct.unpack_from(f"<{n_links}Q", data, at + _HEADER.size)
        kind = bid[2:]
        blocks[at] = (kind, links)
        body = at + _HEADER.size + 8 * n_links
        end = at + length
        if kind == b"DZ" and body + _DZ.size <= end:
            *_, org_len, stored = _DZ.unpack_from(data, body)
            if stored > end - body - _DZ.size:
                raise _refuse("a compressed block runs past its end", name)
            inflated += org_len
        elif kind == b"CG" and body + _CG_DATA.size <= end:
            _, cycles, flags, _, n_data, n_inval = _CG_DATA.unpack_from(data, body)
            groups.append((cycles, flags, n_data, n_inval))
        elif kind == b"CA" and body + _CA_DATA.size <= end:
            arrays.append(body)
        todo.extend(a for a in links if a)
    cap = max_session_bytes()
    if inflated > cap:
        raise _refuse(f"compressed blocks inflate past the {cap >> 20} MiB session cap", name)
    _check_mdf4_counts(data, groups, arrays, size + inflated, name)
    _check_acyclic(blocks, name)


def _check_mdf4_counts(data: bytes, groups, arrays, budget: int, name: str) -> None:
    """Records, VLSD bytes and array elements, each against the bytes the file holds."""
    for cycles, flags, n_data, n_inval in groups:
        if flags & _CG_VLSD:  # a VLSD group: data and inval bytes are one 64-bit total
            if (n_data | n_inval << 32) > budget or cycles > budget:
                raise _refuse("a channel group counts more bytes than the file holds", name)
        elif cycles * max(1, n_data + n_inval) > budget:
            raise _refuse(
                f"a channel group counts {cycles} records, more than the file holds", name
            )
    for body in arrays:
        ndim = _CA_DATA.unpack_from(data, body)[2]
        dims_at = body + _CA_DATA.size
        if dims_at + 8 * ndim > len(data):
            raise _refuse("an array block runs past the end of the file", name)
        n = 1
        for d in struct.unpack_from(f"<{ndim}Q", data, dims_at):
            n *= d
            if n > budget:
                raise _refuse("an array block counts more elements than the file holds", name)


def _check_acyclic(blocks: dict[int, tuple[bytes, tuple[int, ...]]], name: str) -> None:
    """No cycle along the links asammdf follows as chains (an iterative colour DFS)."""

    def chain(at: int) -> list[int]:
        kind, links = blocks[at]
        which = _MDF4_CHAIN_LINKS.get(kind, ())
        if kind == b"CC":  # conversions it reads recursively (cc_ref), not the inverse (3)
            which = range(4, len(links))
        elif which is None:
            which = range(len(links))
        return [links[i] for i in which if i < len(links) and links[i]]

    state: dict[int, int] = {}  # 1: on the current path, 2: done
    for root in blocks:
        if root in state:
            continue
        stack = [(root, iter(chain(root)))]
        state[root] = 1
        while stack:
            at, children = stack[-1]
            nxt = next(children, None)
            if nxt is None:
                state[at] = 2
                stack.pop()
            elif state.get(nxt) == 1:
                raise _refuse("block links form a cycle", name)
            elif nxt not in state:
                state[nxt] = 1
                stack.append((nxt, iter(chain(nxt))))


# ---- MDF 2/3 ---------------------------------------------------------------------------

#: MDF 3 chain blocks: (id, offset of the next link, offset of the first-child link or 0).
_MDF3_CHAIN = {b"DG": (4, 8), b"CG": (4, 8), b"CN": (4, 0)}
_MDF3_CHILD = {b"HD": b"DG", b"DG": b"CG", b"CG": b"CN"}


def _scan_mdf3(data: bytes, name: str) -> None:
    size = len(data)
    end = ">" if struct.unpack_from("<H", data, 24)[0] else "<"  # id_byteorder: 0 = little

    def block(at: int, kind: bytes) -> int:
        """The block's length, once its header is checked."""
        if not 64 <= at <= size - 4 or data[at : at + 2] != kind:
            raise _refuse(f"a link points at no {kind.decode()} block", name)
        length = struct.unpack_from(end + "H", data, at + 2)[0]
        if length < 4 or at + length > size:
            raise _refuse("a block's length runs past the end of the file", name)
        return length

    def link(at: int, offset: int) -> int:
        return struct.unpack_from(end + "I", data, at + offset)[0]

    block(64, b"HD")
    seen: set[int] = set()
    todo = [(link(64, 4), b"DG")]
    while todo:
        at, kind = todo.pop()
        while at:  # one chain, each block once over the whole file
            if at in seen:
                raise _refuse("block links form a cycle", name)
            seen.add(at)
            length = block(at, kind)
            nxt, child = _MDF3_CHAIN[kind]
            if length < max(nxt, child) + 4:
                raise _refuse(f"a {kind.decode()} block is too short", name)
            if kind == b"CG" and length >= 26:
                rec_size, n_records = struct.unpack_from(end + "HI", data, at + 20)
                if n_records * max(1, rec_size) > size:
                    raise _refuse(
                        f"a channel group counts {n_records} records, more than the file holds",
                        name,
                    )
            if child:
                todo.append((link(at, child), _MDF3_CHILD[kind]))
            at = link(at, nxt)


# ---- TDMS ------------------------------------------------------------------------------

_LEAD_IN = 28
_TOC_META, _TOC_BIG_ENDIAN = 1 << 1, 1 << 6
_NO_DATA, _SAME_AS_BEFORE = 0xFFFFFFFF, 0x00000000
_DAQMX = {0x1269: 20, 0x126A: 17}  # raw index header -> bytes per scaler
_INCOMPLETE = 0xFFFFFFFFFFFFFFFF
#: Value sizes of the TDMS data types (bytes); strings (0x20) are length-prefixed.
_TDMS_SIZES = {
    0: 0, 1: 1, 2: 2, 3: 4, 4: 8, 5: 1, 6: 2, 7: 4, 8: 8, 9: 4, 10: 8, 11: 16, 0x19: 4,
    0x1A: 8, 0x1B: 16, 0x21: 1, 0x44: 16, 0x08000C: 8, 0x10000D: 16, 0xFFFFFFFF: 0,
}  # fmt: skip
_STRING = 0x20


def scan_tdms(data: bytes, name: str) -> None:
    """Check a TDMS file's segments and metadata before npTDMS reads them.

    Args:
        data: the file's bytes.
        name: how to name the file in errors.

    Raises:
        InputError: a segment that does not start where the previous one says, an
            offset past its segment, an unknown version or type, or a count (objects,
            properties, values, scalers, widths) the file cannot hold.
    """
    size, pos = len(data), 0
    while size - pos >= _LEAD_IN:
        tag, toc = data[pos : pos + 4], struct.unpack_from("<I", data, pos + 4)[0]
        if tag != b"TDSm":
            raise _refuse("a segment does not start where the previous one ends", name, _TDMS)
        end = ">" if toc & _TOC_BIG_ENDIAN else "<"
        version, next_off, raw_off = struct.unpack_from(end + "IQQ", data, pos + 8)
        if version not in (4712, 4713):
            raise _refuse(f"unknown TDMS version {version}", name, _TDMS)
        meta = pos + _LEAD_IN
        incomplete = next_off == _INCOMPLETE or next_off > size - meta
        stop = size if incomplete else meta + next_off
        if raw_off > stop - meta:
            if incomplete:  # a writer that died mid-metadata: npTDMS stops before it
                return
            raise _refuse("a segment's metadata runs past the segment", name, _TDMS)
        if toc & _TOC_META:
            _TdmsMeta(data, meta, meta + raw_off, end, name).objects()
        if incomplete:
            return
        pos = stop  # forward by at least the lead-in: at most size / 28 segments


class _TdmsMeta:
    """A cursor over one segment's metadata that never reads past its end."""

    def __init__(self, data: bytes, start: int, stop: int, end: str, name: str):
        self.data, self.at, self.stop, self.end, self.name = data, start, stop, end, name
        self.where = (name, _TDMS)

    def _take(self, fmt: str):
        n = struct.calcsize(self.end + fmt)
        if self.at + n > self.stop:
            raise _refuse("metadata runs past its segment", self.name, _TDMS)
        out = struct.unpack_from(self.end + fmt, self.data, self.at)
        self.at += n
        return out if len(out) > 1 else out[0]

    def _count(self, least_bytes: int, what: str) -> int:
        n = self._take("I")
        if n * least_bytes > self.stop - self.at:
            raise _refuse(f"{n} {what} do not fit in the metadata", self.name, _TDMS)
        return n

    def _skip_string(self) -> None:
        n = self._count(1, "string bytes")  # read before self.at is taken
        self.at += n

    def objects(self) -> None:
        for _ in range(self._count(12, "objects")):  # path, raw index, property count
            self._skip_string()
            index = self._take("I")
            if index in _DAQMX:
                self._daqmx(_DAQMX[index])
            elif index not in (_NO_DATA, _SAME_AS_BEFORE):
                dtype, _dim, n_values = self._take("IIQ")
                if dtype not in _TDMS_SIZES and dtype != _STRING:
                    raise _refuse(f"unknown TDMS data type {dtype:#x}", self.name, _TDMS)
                if dtype == _STRING:
                    self._take("Q")  # total bytes of the strings
                if n_values * max(1, _TDMS_SIZES.get(dtype, 1)) > len(self.data):
                    raise _refuse(
                        f"a channel counts {n_values} values, more than the file holds",
                        self.name,
                        _TDMS,
                    )
            for _ in range(self._count(9, "properties")):  # name, type, >= 1 byte
                self._skip_string()
                ptype = self._take("I")
                if ptype == _STRING:
                    self._skip_string()
                elif ptype in _TDMS_SIZES:
                    self.at += _TDMS_SIZES[ptype]
                else:
                    raise _refuse(f"unknown TDMS property type {ptype:#x}", self.name, _TDMS)
                if self.at > self.stop:
                    raise _refuse("metadata runs past its segment", self.name, _TDMS)

    def _daqmx(self, scaler_bytes: int) -> None:
        _dtype, _dim, chunk = self._take("IIQ")
        if chunk > len(self.data):
            raise _refuse("a DAQmx channel counts more values than the file holds", *self.where)
        n = self._count(scaler_bytes, "DAQmx scalers")
        self.at += scaler_bytes * n
        n = self._count(4, "DAQmx raw widths")
        self.at += 4 * n
