"""A light change on a local store, rendered as the farm's workers render it (in Blender).

The farm decides per node whether its maps carry over to the new light key (probes under the old
and the new state) in the task it sends a worker (render_task.task_for with ``previous_light``);
the worker runs it (runner.run_task) and the store takes the result. The tests and the skipping
benchmark take the same path on a store of their own, without a farm.
"""

from addon.blender import runner
from addon.core import render_task as rt


def rebake_for_light(scene, store, keys, settings, new: str, old: str, tolerance: float,
                     check_validity: bool = True) -> runner.BakeSummary:
    """Render ``keys`` for light key ``new`` (the scene set to its state), each node's maps for
    ``old`` carried over where probes under both states differ by at most ``tolerance``."""
    summary = runner.BakeSummary(planned=len(keys))
    source = rt.StoreSource(store)
    for key in keys:
        task = rt.task_for(source, int(key), new, settings, validate=check_validity,
                           previous_light=old, change_tolerance=tolerance)
        for result in runner.run_task(scene, task):
            runner._apply(store, result, summary)
    return summary
