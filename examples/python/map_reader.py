#!/usr/bin/env python3
"""A Python planner: subscribe to the live terraspec map and print the cell at (x, y).

Uses the iceoryx2 Python bindings (``pip install iceoryx2==0.10.0``) and ctypes structures
that mirror ``TerraspecCellV3`` and ``TerraspecMapHeaderV3`` of terraspec-ipc (and
``ipc/include/terraspec.h``) byte for byte. The cells are read in place: a numpy structured
array is a view over the shared-memory sample (no copy of the 25,600 cells), and only the
one cell printed is copied out before the sample is released. It reads keyframes (every
cell, once a second, in the daemon's ring order: ``payload_index`` follows the header's
``cell_order``); a planner that needs every frame's changes applies the updates on
``<prefix>/map/updates`` as ``terraspec_ipc::replica::MapReplica`` and the C ABI do.

Usage: map_reader.py --prefix P --x X --y Y --timeout S

Prints two lines::

    map sequence=... size=WxH resolution=... origin=(..., ...) classes=a,b,...
    cell index=... centre=(..., ...) class=... confidence=... friction=...+-... observations=... flags=... condition=... provenance=... condition_evidence=... condition_since_ns=...

Before it reads, it checks the service's settings against the ones terraspecd creates it
with (``terraspec_ipc::transport::MAP``), as every Rust and C reader does: a service created
by another process with other limits is "not terraspecd's service". A squatter that copies
the exact settings is caught by the map it sends: as ``terraspec_ipc::publisher``, a map is
read only when the iceoryx2 node that published it is named ``terraspecd``. A node's name
is not a credential (see ``docs/reliability.md``, "Threat model").

Exit codes: 0 printed, 1 the point is outside the map window, 2 no map arrived within the
timeout (no daemon on the prefix), the service or its publisher is not terraspecd's, every
subscriber slot is taken, or the daemon speaks another IPC version.
"""

import argparse
import ctypes
import os
import sys
import time
from typing import NoReturn

import iceoryx2 as iox2
import numpy as np

IPC_VERSION = 3
MAX_CLASSES = 16
MAX_CONDITIONS = 4
CLASS_NAME_LEN = 24
NO_CLASS = 255
NO_CONDITION = 255
CELL_OBSERVED = 1
ORDER_ROW_MAJOR = 0
ORDER_RING = 1

# `<prefix>/map` as terraspecd creates it (terraspec_ipc::transport::MAP, MAX_NODES): the
# settings a reader compares, named as iceoryx2's static config names them.
MAP_SERVICE_SETTINGS = {
    "has_safe_overflow": True,
    "subscriber_max_buffer_size": 1,
    "subscriber_max_borrowed_samples": 2,
    "history_size": 1,
    "max_publishers": 1,
    "max_subscribers": 16,
    "max_nodes": 32,
}

# iceoryx2 matches services by type name, size and alignment. The names are the Rust
# `#[type_name(...)]` of terraspec-ipc; Python's default would be the class name.


class Cell(ctypes.Structure):
    """`TerraspecCellV3`: 152 bytes, align 8."""

    _fields_ = [
        ("class_probs", ctypes.c_float * MAX_CLASSES),
        ("condition_probs", ctypes.c_float * MAX_CONDITIONS),
        ("friction_mean", ctypes.c_float),
        ("friction_std", ctypes.c_float),
        ("confidence", ctypes.c_float),
        ("novelty", ctypes.c_float),
        ("evidence", ctypes.c_float),
        ("measured_evidence", ctypes.c_float),
        ("last_observed_ns", ctypes.c_uint64),
        ("last_shift_ns", ctypes.c_uint64),
        ("last_measured_ns", ctypes.c_uint64),
        ("condition_since_ns", ctypes.c_uint64),
        ("observations", ctypes.c_uint32),
        ("measurements", ctypes.c_uint32),
        ("class_id", ctypes.c_uint8),
        ("condition_id", ctypes.c_uint8),
        ("flags", ctypes.c_uint8),
        ("provenance", ctypes.c_uint8),
        ("condition_evidence", ctypes.c_uint8),
        ("reserved", ctypes.c_uint8 * 3),
    ]

    @classmethod
    def type_name(cls) -> str:
        return "TerraspecCellV3"


# The same layout as a numpy structured dtype, for views over shared memory.
CELL_DTYPE = np.dtype(
    {
        "names": [name for name, _ in Cell._fields_],
        "formats": [np.dtype(t) for _, t in Cell._fields_],
        "offsets": [getattr(Cell, name).offset for name, _ in Cell._fields_],
        "itemsize": ctypes.sizeof(Cell),
    }
)


class MapHeader(ctypes.Structure):
    """`TerraspecMapHeaderV3`: 624 bytes, align 8."""

    _fields_ = [
        ("version", ctypes.c_uint32),
        ("class_count", ctypes.c_uint32),
        ("sequence", ctypes.c_uint64),
        ("epoch", ctypes.c_uint64),
        ("keyframe_sequence", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("origin_x", ctypes.c_double),
        ("origin_y", ctypes.c_double),
        ("origin_col", ctypes.c_int64),
        ("origin_row", ctypes.c_int64),
        ("robot_x", ctypes.c_double),
        ("robot_y", ctypes.c_double),
        ("robot_yaw", ctypes.c_double),
        ("resolution", ctypes.c_float),
        ("width", ctypes.c_uint32),
        ("height", ctypes.c_uint32),
        ("band_count", ctypes.c_uint32),
        ("cell_count", ctypes.c_uint32),
        ("kind", ctypes.c_uint32),
        ("cell_order", ctypes.c_uint32),
        ("condition_count", ctypes.c_uint32),
        ("model_id", ctypes.c_uint8 * 16),
        ("class_names", (ctypes.c_char * CLASS_NAME_LEN) * MAX_CLASSES),
        ("condition_names", (ctypes.c_char * CLASS_NAME_LEN) * MAX_CONDITIONS),
    ]

    @classmethod
    def type_name(cls) -> str:
        return "TerraspecMapHeaderV3"

    def class_name(self, class_id: int) -> str:
        if class_id >= min(self.class_count, MAX_CLASSES):
            return "none"
        raw = bytes(self.class_names[class_id]).split(b"\0", 1)[0]
        return raw.decode("utf-8", errors="replace")

    def condition_name(self, condition_id: int) -> str:
        if condition_id >= min(self.condition_count, MAX_CONDITIONS):
            return "none"
        raw = bytes(self.condition_names[condition_id]).split(b"\0", 1)[0]
        return raw.decode("utf-8", errors="replace")

    def payload_index(self, col: int, row: int) -> int:
        """Payload index of window cell (col, row) in the header's cell order."""
        if self.cell_order == ORDER_RING:
            return ((self.origin_row + row) % self.height) * self.width + (self.origin_col + col) % self.width
        return row * self.width + col

    def cell_index(self, x: float, y: float):
        """Payload index of the cell holding map-frame point (x, y); None outside the window."""
        res = float(self.resolution)
        if res <= 0.0:
            return None
        col = int((x - self.origin_x) // res)
        row = int((y - self.origin_y) // res)
        if col < 0 or row < 0 or col >= self.width or row >= self.height:
            return None
        return self.payload_index(col, row)

    def cell_centre(self, index: int):
        """Map-frame centre of the cell at payload index `index`."""
        w, h = max(self.width, 1), max(self.height, 1)
        ring_row, ring_col = divmod(index, w)
        if self.cell_order == ORDER_RING:
            col, row = (ring_col - self.origin_col) % w, (ring_row - self.origin_row) % h
        else:
            col, row = ring_col, ring_row
        res = float(self.resolution)
        return self.origin_x + (col + 0.5) * res, self.origin_y + (row + 0.5) * res


assert ctypes.sizeof(Cell) == 152 and ctypes.alignment(Cell) == 8, "Cell layout drifted"
assert Cell.condition_since_ns.offset == 128 and Cell.condition_evidence.offset == 148, "Cell layout drifted"
assert CELL_DTYPE.itemsize == 152 and CELL_DTYPE.fields["class_id"][1] == 144, "Cell dtype drifted"
assert ctypes.sizeof(MapHeader) == 624 and ctypes.alignment(MapHeader) == 8, "MapHeader layout drifted"


#: The name of terraspecd's iceoryx2 node (``terraspec_ipc::publisher::DAEMON_NODE``).
DAEMON_NODE = "terraspecd"


def fail(message: str) -> NoReturn:
    """Says why on stderr and exits 2: what will not change by waiting."""
    print(f"map_reader: {message}", file=sys.stderr)
    raise SystemExit(2)


def open_map(node, prefix: str):
    """Opens (never creates) `<prefix>/map` and checks it is terraspecd's; None while no
    daemon has created it."""
    name = iox2.ServiceName.new(f"{prefix}/map")
    try:
        service = (
            node.service_builder(name)
            .publish_subscribe(iox2.Slice[Cell])
            .user_header(MapHeader)
            .open()
        )
    except iox2.PublishSubscribeOpenError as e:
        # A type mismatch will not go away by waiting: say so and stop.
        if "Incompatible" in repr(e):
            fail(f"service '{prefix}/map' has other types ({e!r}): IPC version mismatch")
        return None
    check_owner(service, prefix)
    found = service.static_config
    for setting, required in MAP_SERVICE_SETTINGS.items():
        if getattr(found, setting) != required:
            fail(f"service '{prefix}/map' is not terraspecd's service: another process created it "
                 f"with {setting} = {getattr(found, setting)} (terraspec requires {required})")
    return service


def check_owner(service, prefix: str) -> None:
    """With TERRASPEC_IPC_OWNER set (the deployment user's numeric uid), refuses a service
    whose static config file another user owns, as terraspec_ipc::transport does."""
    required = os.environ.get("TERRASPEC_IPC_OWNER", "")
    if not required:
        return
    if not required.isdigit():
        fail(f"TERRASPEC_IPC_OWNER={required!r} is not a numeric uid")
    g = iox2.config.global_config().global_cfg
    path = (f"{g.service_dir.to_string()}/{g.prefix.to_string()}{service.service_hash.as_str}"
            f"{g.service.static_config_storage_suffix.to_string()}")
    try:
        owner = os.stat(path).st_uid
    except OSError as e:
        fail(f"service '{prefix}/map': cannot check its owner (TERRASPEC_IPC_OWNER): {e}")
    if owner != int(required):
        fail(f"service '{prefix}/map' is not terraspecd's service: another process created it "
             f"with owner uid = {owner} (terraspec requires {required})")


def subscribe(service, prefix: str):
    """A subscriber of the map service; every slot taken is said, not raised."""
    try:
        return service.subscriber_builder().create()
    except iox2.SubscriberCreateError as e:
        if "ExceedsMaxSupportedSubscribers" in repr(e):
            fail(f"service '{prefix}/map': all {MAP_SERVICE_SETTINGS['max_subscribers']} subscriber slots "
                 f"are taken (each planner and CLI call on this host holds one; a process holding many "
                 f"shuts the others out, see docs/reliability.md, \"Slot exhaustion\")")
        fail(f"cannot subscribe to '{prefix}/map': {e!r}")


def publisher_name(node_id) -> str:
    """The name of the iceoryx2 node with `node_id`, described as the Rust readers describe it."""
    for state in iox2.Node.list(iox2.ServiceType.Ipc, iox2.config.global_config()):
        viewable = isinstance(state, (iox2.NodeState.Alive, iox2.NodeState.Dead))
        if (state[0].id if viewable else state[0]) != node_id:
            continue
        if not viewable:
            return "an unidentified node (its node file cannot be read)"
        details = state[0].details
        return f"node '{details.name.as_str()}'" if details else "an unidentified node (its node has no details)"
    return "an unidentified node (not in the node list)"


def check_publisher(sample, judged: dict) -> None:
    """Refuses a map another node than terraspecd's published; each node is looked up once."""
    node_id = sample.header.node_id
    who = judged.get(node_id.value)
    if who is None:
        who = judged[node_id.value] = publisher_name(node_id)
    if who != f"node '{DAEMON_NODE}'":
        sample.delete()
        fail(f"not terraspecd's map: it is published by {who}, not terraspecd; refusing it")


def latest_sample(subscriber, judged: dict):
    """The newest waiting keyframe sample and a copy of its header, or None; older samples
    are released unread. `judged` remembers the publishing nodes already looked up."""
    latest = None
    while True:
        sample = subscriber.receive()
        if sample is None:
            return latest
        check_publisher(sample, judged)
        if latest is not None:
            latest[0].delete()
        header = MapHeader.from_buffer_copy(sample.user_header().contents)
        # The element count comes from the sample header: iceoryx2 0.10.0's Python
        # `Sample.payload()` sizes a slice received from a Rust publisher in bytes, not
        # elements (`payload().len()` is 104 times too large), so reading through it runs
        # off the end of the shared memory.
        n = sample.header.number_of_elements
        if n != header.width * header.height:
            sample.delete()
            print(f"map_reader: malformed map #{header.sequence}: {n} cells for a "
                  f"{header.width}x{header.height} window", file=sys.stderr)
            raise SystemExit(1)
        latest = (sample, header)


def cells_view(sample, header: MapHeader) -> np.ndarray:
    """The sample's cells as a numpy structured array over the shared memory itself (no
    copy); valid until the sample is deleted."""
    raw = (ctypes.c_uint8 * (header.cell_count * ctypes.sizeof(Cell))).from_address(sample.payload_ptr)
    return np.frombuffer(raw, dtype=CELL_DTYPE, count=header.cell_count)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--prefix", default="terraspec", help="daemon service prefix (default: terraspec)")
    parser.add_argument("--x", type=float, default=0.0, help="map-frame x (m)")
    parser.add_argument("--y", type=float, default=0.0, help="map-frame y (m)")
    parser.add_argument("--timeout", type=float, default=5.0, help="longest wait for a map (s)")
    args = parser.parse_args()

    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    node = (
        iox2.NodeBuilder.new()
        .name(iox2.NodeName.new("terraspec-py-planner"))
        .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
        .create(iox2.ServiceType.Ipc)
    )
    deadline = time.monotonic() + args.timeout
    service = subscriber = found = None
    judged: dict = {}
    while time.monotonic() < deadline:
        if service is None:
            service = open_map(node, args.prefix)
            if service is not None:
                subscriber = subscribe(service, args.prefix)
        if subscriber is not None:
            found = latest_sample(subscriber, judged)
            if found is not None:
                break
        time.sleep(0.02)
    if found is None:
        print(f"map_reader: no map on prefix '{args.prefix}' within {args.timeout} s", file=sys.stderr)
        return 2

    sample, header = found
    if header.version != IPC_VERSION or header.cell_order not in (ORDER_ROW_MAJOR, ORDER_RING):
        sample.delete()
        print(f"map_reader: map has IPC version {header.version} (cell order {header.cell_order}), "
              f"this reader speaks {IPC_VERSION}", file=sys.stderr)
        return 2
    classes = ",".join(header.class_name(i) for i in range(min(header.class_count, MAX_CLASSES)))
    print(
        f"map sequence={header.sequence} size={header.width}x{header.height} "
        f"resolution={header.resolution:.3f} origin=({header.origin_x:.3f}, {header.origin_y:.3f}) "
        f"classes={classes}"
    )
    index = header.cell_index(args.x, args.y)
    if index is None or index >= header.cell_count:
        sample.delete()
        print(f"map_reader: ({args.x}, {args.y}) lies outside the map window", file=sys.stderr)
        return 1
    cells = cells_view(sample, header)
    cell = cells[index].copy()  # the one cell printed; the rest is never copied
    del cells
    sample.delete()
    cx, cy = header.cell_centre(index)
    observed = cell["flags"] & CELL_OBSERVED and cell["class_id"] != NO_CLASS
    name = header.class_name(int(cell["class_id"])) if observed else "none"
    condition = header.condition_name(int(cell["condition_id"])) if cell["condition_id"] != NO_CONDITION else "none"
    print(
        f"cell index={index} centre=({cx:.3f}, {cy:.3f}) class={name} confidence={cell['confidence']:.3f} "
        f"friction={cell['friction_mean']:.3f}+-{cell['friction_std']:.3f} "
        f"observations={cell['observations']} flags={cell['flags']} condition={condition} "
        f"provenance={cell['provenance']} condition_evidence={cell['condition_evidence']} "
        f"condition_since_ns={cell['condition_since_ns']}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
