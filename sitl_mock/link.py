"""The MAVLink connection of the mock: any pymavlink connection string, with seeded packet loss
and duplication in both directions (for tests), and a parser that never raises.

Loss and duplication act on whole packets: an outgoing MAVLink frame, or an incoming datagram
(for stream links such as TCP or serial: an incoming read).  Each is dropped with probability
``loss``; a packet that survives is delivered twice with probability ``duplicate``.  The two
directions draw from independent generators seeded from ``seed``, so a run is reproducible.
"""

from __future__ import annotations

import ipaddress
import logging
import random
import socket

from ._mavlink import COMPID, SYSID, mavlink, mavutil

log = logging.getLogger("sitl_mock.link")

#: pymavlink ``mavlink_connection`` prefixes followed by HOST:PORT, in the order it tries them
#: (case-sensitive, as there), and whether the socket listens (binds HOST) or connects to it.
_HOST_PORT_PREFIXES = (("tcp:", "connects to"), ("tcpin:", "listens on"), ("udpin:", "listens on"),
                       ("udpout:", "sends to"), ("wsserver:", "listens on"), ("udp:", "listens on"))
#: Local-only transports (Unix domain sockets).
_LOCAL_PREFIXES = ("uds:", "unix:")
#: Broadcast and multicast are never loopback.
_GROUP_PREFIXES = ("udpbcast:", "mcast:")
_LOG_SUFFIXES = ("mavlink", "log", "raw", "tlog")


class LinkError(RuntimeError):
    """The connection could not be opened."""


def _network_host(device: str) -> tuple[str, str] | None:
    """(how, host) for a connection string that pymavlink opens as a network socket, else None.

    Mirrors the dispatch of ``pymavlink.mavutil.mavlink_connection``: HOST:PORT after a known
    prefix; ``ws:HOST:PORT`` / ``wss:HOST:PORT``; and a bare ``HOST:PORT`` (no known prefix, not
    a log file name), which pymavlink opens as a *listening* UDP socket.  Serial ports, files
    and Unix sockets give None."""
    for prefix, how in _HOST_PORT_PREFIXES:
        if device.startswith(prefix):
            return how, device[len(prefix):]
    if device.startswith(_LOCAL_PREFIXES):
        return None
    if device.startswith(("ws:", "wss:")):
        parts = device.split(":")
        return "connects to", (parts[1] + ":" + parts[2]) if len(parts) >= 3 else ""
    if device.startswith(("udpbcast:", "mcast:")):
        return "broadcasts on", device
    low = device.lower()
    if low.endswith((".bin", ".px4log", ".log")) or low.startswith("csv:"):
        return None
    if ":" in device and device.split(".")[-1].lower() not in _LOG_SUFFIXES:
        return "listens on", device
    return None


def check_loopback(device: str) -> None:
    """Raise ValueError unless every network address in a connection string is loopback.

    Listening forms (udpin:, udp:, tcpin:, wsserver:, bare HOST:PORT) must bind a loopback
    address, not 0.0.0.0, ``::`` or an empty host (all interfaces); connecting forms (udpout:,
    tcp:, ws:, wss:) must name one; broadcast/multicast never pass.  Serial ports, files and
    Unix sockets pass."""
    found = _network_host(device)
    if found is None:
        return
    how, hostport = found
    if device.startswith(_GROUP_PREFIXES):
        raise ValueError(f"{device!r}: broadcast/multicast is not loopback (use --allow-remote)")
    host = hostport.rsplit(":", 1)[0] if ":" in hostport else hostport
    host = host.strip("[]")
    if not host:
        raise ValueError(f"{device!r} {how} all interfaces, not loopback (use --allow-remote)")
    try:
        infos = socket.getaddrinfo(host, None, proto=socket.IPPROTO_UDP)
        addrs = {ipaddress.ip_address(info[4][0].split("%")[0]) for info in infos}
    except (OSError, ValueError, UnicodeError) as exc:
        raise ValueError(f"{device!r}: cannot resolve host {host!r}: {exc}") from None
    bad = sorted(str(a) for a in addrs if not a.is_loopback)
    if bad or not addrs:
        raise ValueError(f"{device!r} {how} {', '.join(bad) or host}, not a loopback address (use --allow-remote)")


class Link:
    """pymavlink connection + loss/duplicate wrapper.

    :meth:`send` packs and writes one message; :meth:`read` returns every message that has
    arrived (bad bytes are parsed into MAVLink_bad_data and returned too, never raised).
    """

    def __init__(self, device: str, loss: float = 0.0, duplicate: float = 0.0, seed: int | None = None,
                 udp_timeout_s: float = 15.0):
        if not (0.0 <= loss <= 1.0 and 0.0 <= duplicate <= 1.0):
            raise ValueError("loss and duplicate are probabilities in [0, 1]")
        self.device = device
        self.loss = loss
        self.duplicate = duplicate
        root = random.Random(seed)
        self._rng_out = random.Random(root.getrandbits(64))
        self._rng_in = random.Random(root.getrandbits(64))
        try:
            self.conn = mavutil.mavlink_connection(
                device, source_system=SYSID, source_component=COMPID, udp_timeout=udp_timeout_s,
            )
        except Exception as exc:  # pymavlink raises a variety of things for bad devices
            raise LinkError(f"cannot open {device!r}: {exc}") from exc
        self.datagrams = isinstance(self.conn, mavutil.mavudp)
        # Our own MAVLink 2 encoder writing through the loss wrapper, and a robust parser.
        self.mav = mavlink.MAVLink(self, srcSystem=SYSID, srcComponent=COMPID)
        self._parser = self._new_parser()
        self.sent = self.dropped_out = self.dropped_in = self.duplicated = 0

    @staticmethod
    def _new_parser():
        p = mavlink.MAVLink(None, srcSystem=SYSID, srcComponent=COMPID)
        p.robust_parsing = True
        return p

    @property
    def fileno(self) -> int | None:
        """File descriptor to wait on, if the connection has one."""
        fd = getattr(self.conn, "fd", None)
        return fd if isinstance(fd, int) and fd >= 0 else None

    # -- outgoing -----------------------------------------------------------------------
    def write(self, buf: bytes) -> None:
        """Called by the encoder with one packed frame."""
        if self.loss and self._rng_out.random() < self.loss:
            self.dropped_out += 1
            return
        copies = 2 if self.duplicate and self._rng_out.random() < self.duplicate else 1
        for _ in range(copies):
            try:
                self.conn.write(buf)
            except OSError as exc:
                log.debug("write failed: %s", exc)
        self.duplicated += copies - 1
        self.sent += 1

    def send(self, msg) -> None:
        """Pack and send one message (errors are logged, never raised)."""
        try:
            self.mav.send(msg)
        except Exception as exc:
            log.warning("could not send %s: %s", msg.get_type(), exc)

    # -- incoming -----------------------------------------------------------------------
    def read(self, max_packets: int = 200) -> list:
        """All messages that arrived since the last call (at most ``max_packets`` reads)."""
        out: list = []
        for _ in range(max_packets):
            try:
                data = self.conn.recv()
            except OSError as exc:
                log.debug("recv failed: %s", exc)
                break
            if not data:
                break
            if isinstance(data, str):
                data = data.encode("latin-1")
            if self.loss and self._rng_in.random() < self.loss:
                self.dropped_in += 1
                continue
            copies = 2 if self.duplicate and self._rng_in.random() < self.duplicate else 1
            for _ in range(copies):
                out.extend(self._parse(bytes(data)))
        return out

    def _parse(self, data: bytes) -> list:
        # A UDP datagram carries whole frames: parse each with a fresh parser so that a
        # malformed one cannot swallow the start of the next datagram.
        parser = self._new_parser() if self.datagrams else self._parser
        try:
            msgs = parser.parse_buffer(bytearray(data)) or []
        except Exception as exc:  # robust parsing should not raise, but never trust it
            log.debug("unparseable packet (%d bytes): %s", len(data), exc)
            if not self.datagrams:
                self._parser = self._new_parser()
            return []
        return msgs

    def close(self) -> None:
        try:
            self.conn.close()
        except Exception:
            pass
