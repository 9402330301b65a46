"""The CDR codec of the sample-rate topics and the record blocks, and the stamp helpers.

Only ``common_interfaces`` types are used: ``sensor_msgs/JointState`` serves as a named float
array (``name`` = signal names, ``position`` = values, ``header.stamp`` = simulation time), and
``std_msgs/Float64MultiArray`` carries blocks of recorded rows (see ``docs/protocol.md``).
"""

from __future__ import annotations

import array
import math
import re
import struct
from collections.abc import Sequence

import numpy as np
from builtin_interfaces.msg import Time
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from inverter_plant.ros_messages import short_text
from inverter_plant.ros_names import MAX_SAMPLE_INDEX, SAMPLE, WALL_TIME


class MessageError(ValueError):
    """A sample-rate message that cannot be read: not a JointState, or a bad sample index."""


def samples_to_stamp(sample: int, sample_time: float) -> Time:
    """The stamp ``k * Ts`` as a ``builtin_interfaces/Time``."""
    total = round(sample * sample_time * 1e9)
    seconds, nanoseconds = divmod(total, 1_000_000_000)
    return Time(sec=int(seconds), nanosec=int(nanoseconds))


#: ``builtin_interfaces/Time`` as CDR little-endian: int32 sec, uint32 nanosec.
_STAMP = struct.Struct("<iI")
_STAMP_MARK = (0x1A2B3C4D, 0x2C3D4E5F)  # found once in the template, then cleared


def stamp_bytes(sample: int, sample_time: float) -> bytes:
    """The stamp ``k * Ts`` as the 8 CDR bytes of a ``builtin_interfaces/Time``."""
    seconds, nanoseconds = divmod(round(sample * sample_time * 1e9), 1_000_000_000)
    return _STAMP.pack(int(seconds), int(nanoseconds))


def stamp_array(samples: np.ndarray, sample_time: float) -> np.ndarray:
    """The stamps ``k * Ts`` of many samples: row ``i`` holds the bytes of
    ``stamp_bytes(samples[i], sample_time)`` (the same rounding, in numpy).

    Examples
    --------
    >>> stamps = stamp_array(np.array([0, 3, 150_000]), 5e-5)
    >>> [bytes(row) == stamp_bytes(k, 5e-5) for k, row in zip([0, 3, 150_000], stamps)]
    [True, True, True]
    """
    # rint rounds half to even, as round() does, on the same float64 product.
    total = np.rint(np.asarray(samples, dtype=np.int64) * sample_time * 1e9).astype(np.int64)
    seconds, nanoseconds = np.divmod(total, 1_000_000_000)
    stamps = np.empty(len(total), dtype=[("sec", "<i4"), ("nanosec", "<u4")])
    stamps["sec"], stamps["nanosec"] = seconds, nanoseconds
    return stamps.view(np.uint8).reshape(len(total), 8)


#: The CDR encapsulation header: plain CDR, little-endian.
_CDR_LE = b"\x00\x01\x00\x00"


def clock_bytes(sample: int, sample_time: float) -> bytes:
    """A ``rosgraph_msgs/Clock`` at ``k * Ts``, serialized (its 12 CDR bytes).

    Examples
    --------
    >>> from rosgraph_msgs.msg import Clock
    >>> message = deserialize_message(clock_bytes(150_000, 2e-4), Clock)
    >>> message.clock == samples_to_stamp(150_000, 2e-4)
    True
    """
    return _CDR_LE + stamp_bytes(sample, sample_time)


class NamedArray:
    """A JointState with one fixed list of signal names, as serialized CDR bytes.

    The sample-rate topics carry ``name = ["sample", *signals]``, ``position = [k,
    *values]`` and the run id in ``header.frame_id``. Publishers send bytes
    (``Publisher.publish`` accepts a serialized message) and subscribers take bytes
    (``raw=True``): the message is serialized once by rclpy into a template, cut to its exact
    CDR size (rclpy's output carries 8 bytes past the last field, which strict readers such as
    rosbags refuse), and each sample only writes its values and stamp into a copy of it, and
    reads them back as a float64 view. A message in any other layout (another ``frame_id``,
    extra fields, a different publisher's CDR) is deserialized instead, so every valid
    JointState with these names is accepted.

    Parameters
    ----------
    signal_names : sequence of str
        Names after ``sample``.
    include_sample : bool, default True
        False when `signal_names` already starts with ``sample`` (the state rows).
    frame_id : str, default ""
        The ``header.frame_id`` of the messages encoded (the run id).

    Examples
    --------
    >>> codec = NamedArray(["v_err", "i", "i_inv"], frame_id="run-1")
    >>> data = codec.encode(3, np.array([1.0, 2.0, 3.0]), 3, 5e-5)
    >>> message = deserialize_message(data, JointState)
    >>> list(message.name), list(message.position), message.header.stamp.nanosec
    (['sample', 'v_err', 'i', 'i_inv'], [3.0, 1.0, 2.0, 3.0], 150000)
    >>> codec.read(data)[0], codec.decode(serialize_message(message)).tolist()
    ('run-1', [3.0, 1.0, 2.0, 3.0])
    >>> NamedArray(["v_err"]).decode(data) is None  # other names
    True
    """

    def __init__(self, signal_names: Sequence[str], include_sample: bool = True, frame_id=""):
        names = [SAMPLE, *signal_names] if include_sample else list(signal_names)
        if not names or names[0] != SAMPLE:
            raise ValueError(f"the first name must be {SAMPLE!r}, got {names!r}")
        self.names: list[str] = names
        self.frame_id = str(frame_id)
        self.size = size = len(names)
        marks = np.arange(1.0, size + 1.0) * math.pi * 1e100  # values no name can contain
        message = JointState(name=names, position=array.array("d", marks.tobytes()))
        message.header.stamp = Time(sec=_STAMP_MARK[0], nanosec=_STAMP_MARK[1])
        message.header.frame_id = self.frame_id
        data = serialize_message(message)
        self._stamp_offset = _find_once(data, _STAMP.pack(*_STAMP_MARK))
        self._values_offset = _find_once(data, marks.tobytes())
        self._values_end = self._values_offset + 8 * size
        # The message ends with the empty velocity and effort (two uint32 counts).
        self._end = self._values_end + 8
        # What identifies this layout: the encapsulation kind (CDR, little-endian), every byte
        # between the stamp and the values but the alignment padding (which a serializer
        # leaves uninitialized: it differs between processes), and the empty velocity and
        # effort after the values.
        spans = [(0, data[:2])]
        spans += _cdr_spans(data, self._stamp_offset + 8, len(names))
        spans.append((self._values_end, data[self._values_end : self._end]))
        # One regular expression over the message: the spans literally, anything between them
        # (stamp, padding, values); matching it is one C call per message.
        pattern, at = b"", 0
        for offset, part in spans:
            if offset < at:
                raise RuntimeError("unexpected JointState serialization: overlapping fields")
            pattern += b".{%d}" % (offset - at) + re.escape(part)
            at = offset + len(part)
        # At most the 8 bytes rclpy appends may follow (8-byte alignment of the whole).
        self._layout = re.compile(pattern + b".{0,8}\\Z", re.DOTALL)
        template = bytearray(data[: self._end])
        template[self._stamp_offset : self._stamp_offset + 8] = bytes(8)
        template[self._values_offset : self._values_end] = bytes(8 * size)
        self._template = template
        self._values = np.frombuffer(template, np.float64, size, self._values_offset)
        # ``[sample, *values]`` written into the template in one C call (the same IEEE bytes
        # as a float64 assignment).
        self._pack_values = struct.Struct(f"<{size}d").pack_into
        self._matched: bytes | None = None  # the last message found in this layout

    def encode(
        self, sample: int, values: np.ndarray, stamp_sample: int, sample_time: float
    ) -> bytes:
        """The message ``[sample, *values]`` stamped ``stamp_sample * sample_time``."""
        return self.encode_stamped(sample, values, stamp_bytes(stamp_sample, sample_time))

    def encode_stamped(self, sample: int, values: np.ndarray, stamp: bytes) -> bytes:
        """The message ``[sample, *values]`` with the stamp's 8 CDR bytes (see `stamp_of`).

        `values` is a float array of ``size - 1`` values (a struct.error otherwise).
        """
        template = self._template
        self._pack_values(template, self._values_offset, sample, *values.tolist())
        offset = self._stamp_offset
        template[offset : offset + 8] = stamp
        return bytes(template)

    def encode_row(self, row: np.ndarray, stamp_sample: int, sample_time: float) -> bytes:
        """The message for a row that already starts with the sample index."""
        self._values[:] = row
        offset = self._stamp_offset
        self._template[offset : offset + 8] = stamp_bytes(stamp_sample, sample_time)
        return bytes(self._template)

    def encode_rows(self, rows: np.ndarray, stamps: np.ndarray) -> np.ndarray:
        """The messages of many rows at once, each starting with its sample index: row ``i``
        of the result holds the bytes `encode_row` gives for ``rows[i]`` stamped
        ``stamps[i]`` (8 CDR bytes each, see :func:`stamp_array`).

        Parameters
        ----------
        rows : ndarray, shape (n, size)
        stamps : ndarray of uint8, shape (n, 8)

        Returns
        -------
        ndarray of uint8, shape (n, message size)
        """
        rows = np.ascontiguousarray(rows, dtype="<f8")
        if rows.ndim != 2 or rows.shape[1] != self.size:
            raise ValueError(f"rows must have shape (n, {self.size}), got {rows.shape}")
        messages = np.empty((len(rows), len(self._template)), dtype=np.uint8)
        messages[:] = np.frombuffer(self._template, dtype=np.uint8)
        messages[:, self._stamp_offset : self._stamp_offset + 8] = stamps
        messages[:, self._values_offset : self._values_end] = rows.view(np.uint8)
        return messages

    def _is_template(self, data: bytes) -> bool:
        if data is self._matched:
            return True
        if self._layout.match(data) is None:
            return False
        self._matched = data
        return True

    def read(self, data: bytes) -> tuple[str, np.ndarray] | None:
        """``(frame_id, [sample, *values])`` of a serialized JointState with these names.

        A float64 view of `data` for a message in this codec's layout; a new array for any
        other serialization of a JointState with exactly these names and values; None for a
        JointState with other names or another number of values.

        Raises
        ------
        MessageError
            If `data` is not a serialized JointState.
        """
        if self._is_template(data):
            return self.frame_id, np.frombuffer(data, np.float64, self.size, self._values_offset)
        message = _joint_state(data)
        if message.name != self.names or len(message.position) != self.size:
            return None
        return message.header.frame_id, np.array(message.position, dtype=np.float64)

    def decode(self, data: bytes) -> np.ndarray | None:
        """``[sample, *values]`` of a serialized JointState with these names, else None
        (see `read`)."""
        found = self.read(data)
        return None if found is None else found[1]

    def stamp_of(self, data: bytes) -> bytes:
        """The 8 CDR bytes of a serialized JointState's stamp (to stamp a reply with)."""
        if self._is_template(data):
            return data[self._stamp_offset : self._stamp_offset + 8]
        stamp = _joint_state(data).header.stamp
        return _STAMP.pack(stamp.sec, stamp.nanosec)

    @staticmethod
    def describe(data: bytes) -> str:
        """The names and value count of a serialized JointState, for a diagnostic."""
        try:
            message = _joint_state(data)
        except MessageError as exc:
            return str(exc)
        return short_text(f"{list(message.name)} with {len(message.position)} values", 200)

    @staticmethod
    def sample_of(row: np.ndarray) -> int:
        """The sample index of a decoded row (its first value).

        Raises
        ------
        MessageError
            If the row is empty or its index is not an integer in ``[0, MAX_SAMPLE_INDEX]``.
        """
        if len(row) == 0:
            raise MessageError("empty message: no sample index")
        index = float(row[0]) if type(row) is not np.ndarray else row.item(0)  # no np.float64
        if not (0 <= index <= MAX_SAMPLE_INDEX and index == int(index)):
            raise MessageError(
                f"sample index {index:.6g} is not an integer in [0, 2**53]"
                if math.isfinite(index)
                else f"sample index {index} is not an integer in [0, 2**53]"
            )
        return int(index)


def _joint_state(data: bytes) -> JointState:
    """A serialized JointState, deserialized; MessageError when it is not one."""
    try:
        return deserialize_message(data, JointState)
    except Exception as exc:  # noqa: BLE001 - rclpy raises several kinds for bad bytes
        raise MessageError(
            f"undecodable JointState ({len(data)} bytes): {short_text(exc, 120)}"
        ) from None


def _cdr_spans(data: bytes, offset: int, n_names: int) -> list[tuple[int, bytes]]:
    """The non-padding byte spans of a JointState's frame_id, names and position length.

    CDR aligns each field to its size, counted from the end of the 4-byte encapsulation
    header; strings are a uint32 length (with the NUL) and the bytes.
    """

    def align(at: int, size: int) -> int:
        return at + (-(at - 4)) % size

    spans = []

    def string(at: int) -> int:
        at = align(at, 4)
        (length,) = struct.unpack_from("<I", data, at)
        spans.append((at, data[at : at + 4 + length]))
        return at + 4 + length

    offset = string(offset)  # header.frame_id
    offset = align(offset, 4)
    spans.append((offset, data[offset : offset + 4]))  # the name count
    offset += 4
    for _ in range(n_names):
        offset = string(offset)
    offset = align(offset, 4)
    spans.append((offset, data[offset : offset + 4]))  # the position count
    return spans


def _find_once(data: bytes, part: bytes) -> int:
    offset = data.find(part)
    if offset < 0 or data.find(part, offset + 1) >= 0:
        raise RuntimeError("unexpected JointState serialization: marker not found exactly once")
    return offset


class RecordBlock:
    """Consecutive recorded rows and their wall times, as ``std_msgs/Float64MultiArray``.

    ``layout.dim[0]``: label ``sample``, size = rows in the block; ``layout.dim[1]``: label =
    the column names joined by commas (the row's names, then ``wall_time``), size = columns;
    ``data``: the rows, row-major. The plant ships its recording this way (one message per
    block rather than per sample).

    Parameters
    ----------
    names : sequence of str
        Names of a row; the first is ``sample``.
    capacity : int
        Rows per full block.

    Examples
    --------
    >>> block = RecordBlock(["sample", "x"], capacity=2)
    >>> block.add(np.array([0.0, 1.5]), 10.0), block.add(np.array([1.0, 2.5]), 10.5)
    (False, True)
    >>> data = serialize_message(block.message())
    >>> RecordBlock.decode(data, ["sample", "x"]).tolist()
    [[0.0, 1.5, 10.0], [1.0, 2.5, 10.5]]
    >>> RecordBlock.rows_in(data)
    2
    """

    def __init__(self, names: Sequence[str], capacity: int):
        self.names = list(names)
        self.label = ",".join([*self.names, WALL_TIME])
        self._rows = np.empty((capacity, len(self.names) + 1))
        self.count = 0

    def add(self, row: np.ndarray, wall_time: float) -> bool:
        """Append a row and its wall time; True when the block is full."""
        target = self._rows[self.count]
        target[:-1] = row
        target[-1] = wall_time
        self.count += 1
        return self.count == len(self._rows)

    def message(self) -> Float64MultiArray:
        """The rows added since the last call, as a message; the block is emptied."""
        rows, columns = self.count, self._rows.shape[1]
        message = Float64MultiArray()
        message.layout.dim = [
            MultiArrayDimension(label=SAMPLE, size=rows, stride=rows * columns),
            MultiArrayDimension(label=self.label, size=columns, stride=columns),
        ]
        message.data = array.array("d", self._rows[:rows].tobytes())
        self.count = 0
        return message

    @staticmethod
    def rows_in(data: bytes) -> int:
        """How many rows a serialized block holds (``layout.dim[0].size``), without decoding it.

        Reads the CDR directly: the dimension count, the first label's length, then its size
        (uint32s aligned to 4 after the encapsulation header). 0 for anything else.
        """
        try:
            (dims,) = struct.unpack_from("<I", data, 4)
            (length,) = struct.unpack_from("<I", data, 8)
            offset = 12 + length
            offset += (-(offset - 4)) % 4
            (rows,) = struct.unpack_from("<I", data, offset)
        except struct.error:
            return 0
        return rows if dims == 2 and data[:2] == b"\x00\x01" else 0

    @staticmethod
    def decode(data: bytes, names: Sequence[str]) -> np.ndarray | None:
        """Rows (wall time last) of a serialized block with these row names, else None."""
        message = deserialize_message(data, Float64MultiArray)
        dims = message.layout.dim
        label = ",".join([*names, WALL_TIME])
        if len(dims) != 2 or dims[1].label != label or dims[1].size != len(names) + 1:
            return None
        if len(message.data) != dims[0].size * dims[1].size:
            return None
        return np.frombuffer(message.data, np.float64).reshape(dims[0].size, dims[1].size)
