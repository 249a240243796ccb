"""Batch bake: every target Empty of a collection (or a generated grid) -> one Action each.

`BatchBake` is a `modal_runner.ModalJob`: each step bakes targets for a slice of time
(each warm-started from the previous solution), shows progress -- the window manager's
progress cursor in the UI, a console progress line in background mode -- and can be
stopped between two targets (Esc, or `request_stop`): what was baked stays, the summary
says how far it got. Targets that fail (outside the cover, a verification miss) are
baked anyway and listed; a target that cannot be baked at all is skipped and listed.
"""

import statistics
import sys
import time

import bpy

from .. import modal_runner
from .bake import bake_target, check_target
from .problem import TrainingError, training_setup

GRID_COLLECTION = "DemoBlend Targets"


def collection_targets(collection):
    """The Empties of a collection (and its children), by name."""
    if collection is None:
        raise TrainingError("no target collection: pick the collection of target Empties")
    empties = sorted((o for o in collection.all_objects if o.type == "EMPTY"), key=lambda o: o.name)
    if not empties:
        raise TrainingError(f"collection '{collection.name}' has no Empties to bake toward")
    return empties


def make_grid_targets(context, centre, size, per_side, name):
    """A new collection of `per_side`^3 Empties on a grid (edge `size`) around `centre`."""
    from .coverage import box_grid

    points, _edges = box_grid(centre, size, per_side)
    collection = bpy.data.collections.new(name)
    context.scene.collection.children.link(collection)
    for i, p in enumerate(points):
        empty = bpy.data.objects.new(f"{name}_{i:03d}", None)
        empty.empty_display_size = 0.03
        empty.empty_display_type = "SPHERE"
        empty.location = tuple(p)
        collection.objects.link(empty)
    return collection


class BatchBake(modal_runner.ModalJob):
    """Bake `spec` toward each of `targets` (Empties), a slice of them per step."""

    timer_step_s = 0.01
    redraws_viewport = False
    undo_refused = "Undo is off during a batch bake: press Esc to stop it first"
    #: seconds of baking per step (the UI stays responsive between steps)
    step_budget_s = 0.1

    def __init__(self, spec, targets, *, push_nla=False, frame_start=1, console=None):
        self.spec = spec
        self.target_names = [t.name for t in targets]
        for target in targets:
            check_target(target)
        self.push_nla = push_nla
        self.frame_start = frame_start
        self.console = bpy.app.background if console is None else console
        self.outcomes = []
        self.failures = []          # (target name, message)
        self.next_index = 0
        self.stop_reason = None
        self.elapsed_s = 0.0
        self._messages = []
        self._progress_open = False
        self._warm = None
        self._setup = None

    @property
    def total(self):
        return len(self.target_names)

    @property
    def done(self):
        return self.next_index >= self.total

    def start(self, context):
        self._setup = training_setup(self.spec)
        self._previous_frame = context.scene.frame_current
        if not self.console and context.window_manager is not None:
            context.window_manager.progress_begin(0, self.total)
            self._progress_open = True

    def step(self, context):
        t0 = time.perf_counter()
        while not self.done and self.stop_reason is None:
            self._bake_next(context)  # at least one per step, then as many as the budget allows
            if time.perf_counter() - t0 >= self.step_budget_s:
                break
        self.elapsed_s += time.perf_counter() - t0
        self._progress(context)
        if self.done or self.stop_reason is not None:
            self._finish(context)
            return True
        return False

    def _bake_next(self, context):
        name = self.target_names[self.next_index]
        self.next_index += 1
        target = bpy.data.objects.get(name)
        try:
            if target is None:
                raise TrainingError(f"the target '{name}' was deleted")
            setup = self._setup
            if any(kind == "HEIGHT_RANGE" for kind in setup.kinds):
                setup = training_setup(self.spec, target)  # height ranges can differ per target
            outcome = bake_target(context, self.spec, target, frame_start=self.frame_start, push_nla=self.push_nla,
                                  warm_start=self._warm, setup=setup)
        except TrainingError as exc:
            self.failures.append((name, str(exc)))
            return
        self._warm = outcome.result
        self.outcomes.append(outcome)
        if not outcome.reached:
            self.failures.append((name, outcome.cover_text()))
        elif not outcome.verified:
            self.failures.append((name, f"Blender pose {outcome.residual_m * 1000:.2f} mm from the solver"))

    def _progress(self, context):
        if self._progress_open:
            context.window_manager.progress_update(self.next_index)
        elif self.console:
            sys.stdout.write(f"\rDemoBlend batch bake '{self.spec.name}': {self.next_index}/{self.total} "
                             f"({self.elapsed_s:.1f} s)")
            if self.done or self.stop_reason is not None:
                sys.stdout.write("\n")
            sys.stdout.flush()

    def request_stop(self, reason):
        self.stop_reason = reason

    def abort(self, reason):
        self.stop_reason = self.stop_reason or reason
        self._close_progress(bpy.context)

    def _close_progress(self, context):
        if self._progress_open:
            context.window_manager.progress_end()
            self._progress_open = False

    def _finish(self, context):
        self._close_progress(context)
        context.scene.frame_set(self._previous_frame)
        self._messages.append(("WARNING" if self.failures or self.stop_reason else "INFO", self.summary_text()))
        for name, text in self.failures[:10]:
            self._messages.append(("WARNING", f"{name}: {text}"))

    def summary(self):
        """Counts and error statistics of what was baked (JSON-ready)."""
        errors_mm = [max(o.errors) * 1000.0 for o in self.outcomes]
        residual = [o.residual_m * 1000.0 for o in self.outcomes]
        return {
            "cluster": self.spec.name, "targets": self.total, "baked": len(self.outcomes),
            "cancelled": self.stop_reason is not None and not self.done, "stop_reason": self.stop_reason or "",
            "failed": len(self.failures), "not_reached": sum(1 for o in self.outcomes if not o.reached),
            "outside_cover": sum(1 for o in self.outcomes if o.outside_cover),
            "error_mm_median": statistics.median(errors_mm) if errors_mm else None,
            "error_mm_max": max(errors_mm) if errors_mm else None,
            "baked_vs_solver_mm_max": max(residual) if residual else None,
            "seconds": self.elapsed_s, "actions": [o.action_name for o in self.outcomes],
            "failures": [{"target": n, "message": m} for n, m in self.failures],
        }

    def summary_text(self):
        s = self.summary()
        head = (f"Batch bake '{self.spec.name}': {s['baked']} of {s['targets']} targets baked in {s['seconds']:.1f} s"
                + (f" (stopped: {self.stop_reason})" if s["cancelled"] else ""))
        if s["baked"]:
            head += (f"; error median {s['error_mm_median']:.2f} mm, max {s['error_mm_max']:.2f} mm; Blender pose "
                     f"within {s['baked_vs_solver_mm_max']:.3f} mm of the solver")
        if s["failed"]:
            head += (f"; {s['failed']} with problems ({s['not_reached']} not reached, {s['outside_cover']} of them "
                     f"outside the cover)")
        return head

    def pop_messages(self):
        out, self._messages = self._messages, []
        return out

    @property
    def succeeded(self):
        return bool(self.outcomes)

    @property
    def header_text(self):
        return f"Batch bake '{self.spec.name}': {self.next_index}/{self.total}  (Esc stops)"
