"""A structural check of MATLAB v5 ``.mat`` files, run before :func:`scipy.io.loadmat` reads one.

scipy's v5 reader is not hardened against corrupt input: a single changed byte
(an element tag with an unknown data type, a size that runs past its parent)
can crash the interpreter with a segmentation fault instead of raising. This
module walks the element tree — tags, sizes, array headers, struct and cell
layout, and the zlib streams of compressed elements — without interpreting the
data, and names the first inconsistency it finds, so that a damaged file is a
:class:`~maps.errors.DataError` like any other bad input. It accepts every
file MATLAB and :func:`scipy.io.savemat` write (v4 and v7.3/HDF5 files are
left to scipy, which refuses them cleanly).
"""

from __future__ import annotations

import struct
import zlib

# data types of the v5 format (MATLAB's "MAT-File Format", table 1-1); 8, 10, 11 are reserved
MI_INT8, MI_UINT8, MI_INT16, MI_UINT16, MI_INT32, MI_UINT32, MI_SINGLE = 1, 2, 3, 4, 5, 6, 7
MI_DOUBLE, MI_INT64, MI_UINT64, MI_MATRIX, MI_COMPRESSED, MI_UTF8, MI_UTF16, MI_UTF32 = 9, 12, 13, 14, 15, 16, 17, 18
ITEMSIZE = {MI_INT8: 1, MI_UINT8: 1, MI_INT16: 2, MI_UINT16: 2, MI_INT32: 4, MI_UINT32: 4, MI_SINGLE: 4,
            MI_DOUBLE: 8, MI_INT64: 8, MI_UINT64: 8, MI_UTF8: 1, MI_UTF16: 2, MI_UTF32: 4}
# array classes
MX_CELL, MX_STRUCT, MX_OBJECT, MX_CHAR, MX_SPARSE = 1, 2, 3, 4, 5
MX_NUMERIC = frozenset(range(6, 16))  # double, single, int8 … uint64
MX_OPAQUE = frozenset((16, 17))  # function handles and MATLAB objects: scipy reads them as opaque blobs
_COMPLEX, _GLOBAL, _LOGICAL = 0x08, 0x04, 0x02  # bits of the array-flags byte
_MAX_DEPTH = 64
_MAX_INFLATED = 1 << 32  # 4 GiB: beyond it, refuse rather than inflate


class MatFileError(ValueError):
    """The file is not a well-formed MAT v5 file (the message says where)."""


def check_mat_bytes(data: bytes) -> None:
    """Raise :class:`MatFileError` if ``data`` is not a structurally sound MAT v5 file.

    Files that are not v5 (a v4 file, a v7.3 HDF5 file) pass unchecked: scipy
    reads v4 and refuses v7.3 by itself. The messages give byte offsets (of
    the inflated stream, for a compressed element).
    """
    if len(data) < 128:
        raise MatFileError(f"{len(data)} bytes: shorter than the 128-byte MAT header")
    mark = data[126:128]
    if mark not in (b"IM", b"MI") or data[:4] == b"\x89HDF":
        return  # not a v5 header: scipy decides (v4 or a clear error)
    walker = _Walker("<" if mark == b"IM" else ">")
    for mdtype, start, end in walker.elements(data, 128, len(data), top=True):
        if mdtype == MI_COMPRESSED:
            inflated = _inflate(data[start:end], start)
            inner = walker.elements(inflated, 0, len(inflated))
            if not inner or any(t != MI_MATRIX for t, _, _ in inner):
                raise MatFileError(f"compressed element at byte {start - 8}: expected one matrix inside")
            for _t, s, e in inner:
                walker.matrix(inflated, s, e, 0)
        elif mdtype == MI_MATRIX:
            walker.matrix(data, start, end, 0)
        else:
            raise MatFileError(f"byte {start - 8}: top-level element of data type {mdtype}; expected a matrix")


def _inflate(payload: bytes, where: int) -> bytes:
    d = zlib.decompressobj()
    try:
        out = d.decompress(payload, _MAX_INFLATED)
    except zlib.error as exc:
        raise MatFileError(f"compressed element at byte {where - 8}: corrupt zlib stream ({exc})") from exc
    if d.unconsumed_tail:
        raise MatFileError(f"compressed element at byte {where - 8}: inflates to more than {_MAX_INFLATED} bytes")
    if not d.eof:
        raise MatFileError(f"compressed element at byte {where - 8}: the zlib stream is truncated")
    return out


_KNOWN = frozenset(ITEMSIZE) | {MI_MATRIX, MI_COMPRESSED}


class _Walker:
    """Walks elements and matrices of one byte order (struct formats compiled once: files hold 10⁵ matrices)."""

    def __init__(self, endian: str) -> None:
        self.u32 = struct.Struct(endian + "I")
        self.two_u32 = struct.Struct(endian + "II")
        self.i32 = struct.Struct(endian + "i")
        self.endian = endian

    def elements(self, buf: bytes, pos: int, end: int, top: bool = False) -> list[tuple[int, int, int]]:
        """(data type, payload start, payload end) of each element in ``buf[pos:end]``."""
        out = []
        u32, two_u32 = self.u32, self.two_u32
        while pos < end:
            if end - pos < 8:
                if top and not buf[pos:end].strip(b"\x00"):
                    break  # zero padding at the end of a file
                raise MatFileError(f"truncated element tag at byte {pos}")
            (word,) = u32.unpack_from(buf, pos)
            if word >> 16:  # small data element: type and size in one word, up to 4 bytes of data
                mdtype, nbytes = word & 0xFFFF, word >> 16
                if nbytes > 4:
                    raise MatFileError(f"small element at byte {pos} claims {nbytes} bytes (at most 4)")
                start, stop, nxt = pos + 4, pos + 4 + nbytes, pos + 8
            else:
                mdtype, nbytes = two_u32.unpack_from(buf, pos)
                start, stop = pos + 8, pos + 8 + nbytes
                nxt = stop if mdtype == MI_COMPRESSED else start + ((nbytes + 7) & ~7)
            if mdtype not in _KNOWN:
                raise MatFileError(f"element at byte {pos} has unknown data type {mdtype}")
            if stop > end:
                raise MatFileError(f"element at byte {pos} claims {nbytes} bytes, past the end at byte {end}")
            out.append((mdtype, start, stop))
            pos = nxt
        return out

    def matrix(self, buf: bytes, start: int, end: int, depth: int) -> None:
        """One miMATRIX payload ``buf[start:end]``: array flags, dimensions, name, then what its class holds."""
        if start == end:
            return  # an empty matrix (MATLAB writes these for empty cells)
        if depth > _MAX_DEPTH:
            raise MatFileError(f"matrix at byte {start}: matrices nested more than {_MAX_DEPTH} deep")
        subs = self.elements(buf, start, end)
        if len(subs) < 3:
            raise MatFileError(f"matrix at byte {start}: lacks its flags, dimensions or name")
        (ft, fs, fe), (dt, ds, de), (nt, _ns, _ne) = subs[0], subs[1], subs[2]
        if ft != MI_UINT32 or fe - fs != 8:
            raise MatFileError(f"matrix at byte {start}: bad array-flags element")
        mclass, flags = (buf[fs], buf[fs + 1]) if self.endian == "<" else (buf[fs + 3], buf[fs + 2])
        if flags & ~(_COMPLEX | _GLOBAL | _LOGICAL):
            raise MatFileError(f"matrix at byte {start}: unknown array flags {flags:#04x}")
        complex_ = bool(flags & _COMPLEX)
        if (complex_ or flags & _LOGICAL) and mclass not in MX_NUMERIC and mclass != MX_SPARSE:
            raise MatFileError(f"matrix at byte {start}: complex or logical flag on an array of class {mclass}")
        if dt != MI_INT32 or (de - ds) % 4 or de - ds < 8:
            raise MatFileError(f"matrix at byte {start}: bad dimensions element")
        count = 1
        for (d,) in self.i32.iter_unpack(buf[ds:de]):
            if d < 0:
                raise MatFileError(f"matrix at byte {start}: negative dimension {d}")
            count *= d
        if nt not in (MI_INT8, MI_UINT8):
            raise MatFileError(f"matrix at byte {start}: bad name element")
        rest = subs[3:]
        if mclass in MX_NUMERIC:
            if len(rest) != 1 + complex_:
                raise MatFileError(f"matrix at byte {start}: expected {1 + complex_} data elements "
                                   f"({'complex' if complex_ else 'real'}), found {len(rest)}")
            for t, s, e in rest:
                if t not in ITEMSIZE or (e - s) != count * ITEMSIZE[t]:
                    raise MatFileError(f"matrix at byte {start}: {e - s} bytes of data for {count} values of type {t}")
        elif mclass == MX_CHAR:
            if len(rest) != 1 or rest[0][0] not in ITEMSIZE:
                raise MatFileError(f"matrix at byte {start}: expected one text element")
        elif mclass == MX_SPARSE:
            if len(rest) != 3 + complex_ or any(t not in ITEMSIZE for t, _, _ in rest):
                raise MatFileError(f"matrix at byte {start}: expected the sparse index and value elements")
        elif mclass == MX_CELL:
            if len(rest) != count or any(t != MI_MATRIX for t, _, _ in rest):
                raise MatFileError(f"matrix at byte {start}: expected {count} cell matrices, "
                                   f"found {len(rest)} elements")
            for _t, s, e in rest:
                self.matrix(buf, s, e, depth + 1)
        elif mclass in (MX_STRUCT, MX_OBJECT):
            if mclass == MX_OBJECT:
                if not rest or rest[0][0] not in (MI_INT8, MI_UINT8):
                    raise MatFileError(f"matrix at byte {start}: expected the class name of the object")
                rest = rest[1:]
            if len(rest) < 2 or rest[0][0] != MI_INT32 or rest[0][2] - rest[0][1] != 4:
                raise MatFileError(f"matrix at byte {start}: expected the field-name length of the struct")
            (name_len,) = self.i32.unpack_from(buf, rest[0][1])
            names_t, names_s, names_e = rest[1]
            if name_len <= 0 or names_t not in (MI_INT8, MI_UINT8) or (names_e - names_s) % name_len:
                raise MatFileError(f"matrix at byte {start}: bad struct field names")
            n_fields = (names_e - names_s) // name_len
            fields = rest[2:]
            if len(fields) != count * n_fields or any(t != MI_MATRIX for t, _, _ in fields):
                raise MatFileError(f"matrix at byte {start}: expected {count} × {n_fields} field matrices, "
                                   f"found {len(fields)} elements")
            for _t, s, e in fields:
                self.matrix(buf, s, e, depth + 1)
        elif mclass not in MX_OPAQUE:
            raise MatFileError(f"matrix at byte {start}: unknown array class {mclass}")
