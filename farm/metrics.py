"""The farm's Prometheus metrics (``GET /api/v1/stats``), read from its parts at scrape time.

A custom collector of prometheus_client: the counters live where they are counted (map tree,
heat table, queue, supervisor, writer, events) and are only read here.
"""

from __future__ import annotations

import psutil
from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily


class FarmCollector:
    def __init__(self, farm):
        self.farm = farm

    def collect(self):
        farm = self.farm
        mt, heat = farm.maptree, farm.maptree.heat_table
        sup = farm.supervisor
        ws = sup.stats if sup else None

        def counter(name, help_text, value):
            return CounterMetricFamily(f"gimap_{name}", help_text, value=value)

        def gauge(name, help_text, value):
            return GaugeMetricFamily(f"gimap_{name}", help_text, value=value)

        mt.fold_visits()
        yield counter("locates_total", "locate requests answered", mt.counters["locates"])
        yield counter("heat_hits_total", "heat table hits", heat.hits)
        yield counter("heat_misses_total", "heat table misses", heat.misses)
        yield gauge("heat_hit_rate", "heat table hit rate", heat.hit_rate)
        yield gauge("heat_table_size", "leaves in the heat table", len(heat))
        yield gauge("queue_depth", "render tasks queued", len(mt.queue))
        yield counter("tasks_dropped_total", "queued tasks dropped", mt.queue.dropped)
        yield counter("renders_total", "nodes rendered", ws.renders if ws else 0)
        yield counter("previews_total",
                      "fast low-sample renders delivered before the full-quality one",
                      ws.previews if ws else 0)
        yield counter("bases_carried_total",
                      "GI bases kept from a node's previous maps on a light change, not rendered",
                      ws.bases_carried if ws else 0)
        yield counter("carried_over_total",
                      "maps carried over to a new light key without a render",
                      ws.carried_over if ws else 0)
        yield counter("not_needed_total", "nodes found not needed (their ancestor predicts them)",
                      ws.not_needed if ws else 0)
        yield counter("probe_renders_total", "probe cubes rendered", ws.probes if ws else 0)
        yield counter("render_seconds_total", "seconds spent rendering",
                      ws.render_seconds if ws else 0.0)
        yield counter("render_failures_total", "tasks failed after their retries",
                      ws.failures if ws else 0)
        yield counter("results_refused_total", "render results the writer refused (bad maps)",
                      farm.writer.refused)
        yield gauge("blocked_nodes", "(node, light key) pairs blocklisted after repeated failures",
                    len(mt.blocklist()))
        yield counter("worker_restarts_total", "workers replaced after dying, hanging or "
                      "failing to start", ws.restarts if ws else 0)
        yield counter("worker_replaced_for_failures_total",
                      "workers replaced after failing several tasks in a row",
                      ws.replaced_for_failures if ws else 0)
        yield counter("worker_recycles_total", "workers recycled", ws.recycles if ws else 0)
        yield counter("worker_losses_total", "render attempts lost to a worker that died, hung "
                      "or went (never counted against the node)", ws.worker_losses if ws else 0)
        yield counter("server_errors_total", "render attempts lost to the server (building the "
                      "task, storing the result); the worker is kept",
                      ws.server_errors if ws else 0)
        yield gauge("workers_busy", "workers rendering now", ws.busy if ws else 0)
        yield counter("light_changes_total", "light changes", mt.counters["light_changes"])
        yield gauge("light_states", "light states known (capped by --max-light-states)",
                    len(mt.light_states))
        yield counter("light_states_deleted_total",
                      "least recently used light states deleted with their maps",
                      farm.writer.light_states_deleted)
        yield counter("bytes_served_total", "map bytes sent", farm.bytes_served)
        yield counter("events_dropped_total", "events dropped for subscribers too far behind",
                      farm.events.dropped)
        memory = GaugeMetricFamily("gimap_worker_resident_bytes",
                                   "resident memory of the local render workers",
                                   labels=["pid"])
        local = sup is not None and farm.backend_name == "local"  # Ray's may be elsewhere
        for pid in (sup.worker_pids() if local else []):
            try:
                memory.add_metric([str(pid)], psutil.Process(pid).memory_info().rss)
            except psutil.Error:  # it just recycled
                pass
        yield memory


def metrics_text(farm) -> tuple[bytes, str]:
    registry = CollectorRegistry(auto_describe=False)
    registry.register(FarmCollector(farm))
    return generate_latest(registry), CONTENT_TYPE_LATEST
