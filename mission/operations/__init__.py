"""Running the service as a system service: its metrics and health for IT, the journal, systemd's watchdog.

- ``metrics``: what the metrics say, computed from a ``Snapshot`` of the service (pure), and
  the timings the service feeds (``Tally``: plan seconds, order round trips);
- ``health``: what is wrong, as rules over the same snapshot, and whether the service is alive
  for the watchdog (pure);
- ``exporter``: the thin adapter: the snapshot taken from a running ``MissionService``, a
  ``prometheus_client`` collector over it and the HTTP server of ``/metrics`` and ``/healthz``
  (``patrol serve --metrics HOST:PORT``);
- ``journal``: log records as journald fields (its native protocol) under systemd;
- ``notify``: ``sd_notify`` (READY, STOPPING, WATCHDOG) and the watchdog's thread.
"""
