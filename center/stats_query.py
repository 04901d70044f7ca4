"""The center's stats as JSON for any Zenoh client: a queryable on the stats key
(`z_get -s 'mrmap/<fleet>/center/stats'`) answers the current counts as application/json;
the periodic publication on the same key stays msgpack for mrmap's own processes."""

from __future__ import annotations

import json
import logging
import queue
import time

import zenoh

from mrmap.protocol import keys

from .stats import CenterCounters

log = logging.getLogger("mrmap.center")


def stats_json(counters: CenterCounters, inbox: queue.Queue) -> str:
    """The fields of protocol.messages.Stats, now, as JSON text."""
    registered, rejected, p50, p99 = counters.snapshot()
    return json.dumps({"stamp": time.time(), "queue_depth": inbox.qsize(),
                       "registered": registered, "rejected": rejected,
                       "latency_p50_ms": p50, "latency_p99_ms": p99})


def declare_stats_queryable(session: zenoh.Session, fleet: str, counters: CenterCounters,
                            inbox: queue.Queue):
    """The queryable (undeclare it at shutdown)."""
    key = keys.center_stats_key(fleet)

    def on_query(query: zenoh.Query) -> None:
        try:
            query.reply(key, stats_json(counters, inbox),
                        encoding=zenoh.Encoding.APPLICATION_JSON)
        except Exception as e:  # noqa: BLE001 - a failed reply must not reach Zenoh
            log.warning("stats query %s: %s", query.key_expr, e)
        finally:
            query.drop()

    return session.declare_queryable(key, on_query)
