"""Live view of a trial in Foxglove: the identifier's streams on a Foxglove WebSocket server.

Every message the identifier records goes out on the same topic, encoding and schema as in
its MCAP log (the contract's JSON channels with their JSON Schemas, and the Foxglove-native
``/tf``, ``/vehicle/pose`` and ``/events`` channels), through the Foxglove SDK's server
(``foxglove-sdk``, the ``foxglove`` optional extra). Open Foxglove, "Open connection",
``ws://127.0.0.1:8765``, and the layout docs/foxglove/trial-layout.json shows the trial as it
runs. The server binds 127.0.0.1 unless told another host.

``python -m pytest tests/test_live.py`` connects with Foxglove's own client
(``@foxglove/ws-protocol``, run by node) and checks what it receives against the log.
"""

from __future__ import annotations

import logging

from auv_excite.core.errors import AuvExciteError

__all__ = ["LiveView", "LiveViewError", "parse_address"]

log = logging.getLogger(__name__)


class LiveViewError(AuvExciteError):
    """The live view could not be set up (no foxglove-sdk, a bad address, a port in use)."""


def parse_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` -> (host, port); the host defaults to 127.0.0.1.

    Examples
    --------
    >>> parse_address("8765"), parse_address("0.0.0.0:9000")
    (('127.0.0.1', 8765), ('0.0.0.0', 9000))
    """
    host, _, port = str(text).rpartition(":")
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not 0 <= number <= 65535:
        raise LiveViewError(
            f"live view address {text!r}: expected [HOST:]PORT with a port in 0..65535 "
            "(0: any free port), e.g. 8765 or 127.0.0.1:8765"
        )
    return host or "127.0.0.1", number


class LiveView:
    """A Foxglove WebSocket server fed with the recorder's messages.

    Parameters
    ----------
    address : str
        ``[HOST:]PORT`` to bind (port 0: a free one; see :attr:`port`).
    name : str
        Server name shown by clients.
    channels : iterable of tuple, optional
        ``(topic, message_encoding, schema_name, schema_encoding, schema_data)`` of the
        channels to declare before the server accepts clients
        (:func:`~auv_excite.middleware.recording.mirror_channels`). A channel first made
        while a client connects can be advertised to it and then refused when it
        subscribes ("attempted to subscribe to unknown channel", foxglove-sdk 0.30), so
        that client never gets its messages; channels declared first are advertised to
        every client whole. Other topics are still declared on first use.

    Its :meth:`message` is what :class:`~auv_excite.middleware.recording.McapRecorder` calls
    for each message it writes (its ``mirror``); :meth:`close` stops the server.
    """

    def __init__(self, address: str = "127.0.0.1:8765", *, name: str = "auv-excite",
                 channels=()):  # fmt: skip
        try:
            import foxglove  # the optional foxglove-sdk: only where a live view is asked for
        except ImportError:
            raise LiveViewError(
                "the live view needs foxglove-sdk: pip install 'auv-excite[foxglove]'"
            ) from None
        host, port = parse_address(address)
        self._fox = foxglove
        self._context = foxglove.Context()
        self._channels: dict[str, object] = {}
        for spec in channels:
            self._declare(*spec)
        try:
            self._server = foxglove.start_server(
                name=name, host=host, port=port, context=self._context
            )
        except Exception as exc:  # the SDK raises its own error for a port in use
            for channel in self._channels.values():
                channel.close()
            raise LiveViewError(f"live view on {host}:{port}: {exc}") from None
        self.host, self.port = host, int(self._server.port)
        self.sent = 0
        log.warning("live view: Foxglove WebSocket server on ws://%s:%d", self.host, self.port)

    def message(self, topic, encoding, schema_name, schema_encoding, schema_data, data,
                log_time_ns) -> None:  # fmt: skip
        """Send one message on ``topic`` (its channel advertised on first use)."""
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._declare(topic, encoding, schema_name, schema_encoding, schema_data)
        channel.log(bytes(data), log_time=int(log_time_ns))
        self.sent += 1

    def has_subscribers(self, topic: str) -> bool:
        """Whether a client is subscribed to ``topic`` (False for a topic not declared)."""
        channel = self._channels.get(topic)
        return channel is not None and channel.has_sinks()

    def _declare(self, topic, encoding, schema_name, schema_encoding, schema_data):
        schema = self._fox.Schema(name=schema_name, encoding=schema_encoding,
                                  data=bytes(schema_data))  # fmt: skip
        channel = self._fox.Channel(topic, schema=schema, message_encoding=encoding,
                                    context=self._context)  # fmt: skip
        self._channels[topic] = channel
        return channel

    def close(self) -> None:
        """Stop the server (clients are disconnected)."""
        for channel in self._channels.values():
            channel.close()
        self._server.stop()
