"""Vehicle drivers chosen by URI scheme, from one registry.

Parsing a URI is pure; nothing is opened until `await driver.open()`. Known schemes:
`ardrone://HOST[?...]` (see `drivers.ardrone.driver`) and `mavlink:LINK[?...]` (see
`drivers.mavlink.driver`). Pose sources likewise: `natnet://` (drivers.natnet.session),
`udp://` (drivers.udppose), `zenoh://` (drivers.zenohpose).
"""

from __future__ import annotations

from collections.abc import Callable

from drivers.base import VehicleDriver
from drivers.errors import UriError
from drivers.pose import PoseSource


def _ardrone(uri: str) -> VehicleDriver:
    from drivers.ardrone.driver import ArDroneDriver

    return ArDroneDriver.from_uri(uri)


def _mavlink(uri: str) -> VehicleDriver:
    from drivers.mavlink.driver import MavlinkDriver

    return MavlinkDriver.from_uri(uri)


VEHICLES: dict[str, Callable[[str], VehicleDriver]] = {"ardrone": _ardrone, "mavlink": _mavlink}


def register_vehicle(scheme: str, factory: Callable[[str], VehicleDriver]) -> None:
    """Add a scheme whose driver needs what only the application has (the `sim` scheme needs
    the avoidance models as its plant)."""
    VEHICLES[scheme] = factory


def scheme_of(uri: str) -> str:
    return uri.partition(":")[0].lower()


def vehicle_driver(uri: str) -> VehicleDriver:
    """The driver for `uri`, not yet open; UriError naming the known schemes otherwise."""
    scheme = scheme_of(uri)
    factory = VEHICLES.get(scheme)
    if factory is None or ":" not in uri:
        raise UriError(
            f"unknown vehicle URI {uri!r}: known schemes are "
            + ", ".join(f"{s}:" for s in sorted(VEHICLES))
        )
    return factory(uri)


def _natnet(uri: str) -> PoseSource:
    from drivers.natnet.client import NatNetPoseSource

    return NatNetPoseSource(uri)


def _udp(uri: str) -> PoseSource:
    from drivers.udppose import UdpPoseSource

    return UdpPoseSource(uri)


def _zenoh(uri: str) -> PoseSource:
    from drivers.zenohpose import ZenohPoseSource

    return ZenohPoseSource(uri)


POSES: dict[str, Callable[[str], PoseSource]] = {
    "natnet": _natnet,
    "udp": _udp,
    "zenoh": _zenoh,
}


def register_pose(scheme: str, factory: Callable[[str], PoseSource]) -> None:
    """Add a pose scheme whose source needs what only the application has (`vehicle://`
    needs the vehicle's driver)."""
    POSES[scheme] = factory


def pose_source(uri: str) -> PoseSource:
    """The pose source for `uri`, not yet open; UriError naming the known schemes otherwise."""
    scheme = scheme_of(uri)
    factory = POSES.get(scheme)
    if factory is None or "://" not in uri:
        raise UriError(
            f"unknown pose URI {uri!r}: known schemes are "
            + ", ".join(f"{s}://" for s in sorted(POSES))
        )
    return factory(uri)
