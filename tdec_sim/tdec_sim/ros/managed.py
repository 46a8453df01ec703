"""Managed nodes: the world and the trainer as rclpy lifecycle nodes, started at once by default.

The states are ROS 2's node lifecycle (``lifecycle_msgs``; services ``<node>/change_state``,
``<node>/get_state``, ...; ``ros2 lifecycle set /world configure`` on a full install):

- unconfigured -- parameters are declared and checked (``ros2 param`` works); nothing else exists;
- configure -> inactive -- the node builds what its parameters describe (the world its scenario,
  publishers, subscriptions and services; the trainer its learner, resumed from its checkpoint);
- activate -> active -- it works (the world steps, the trainer subscribes and learns);
- deactivate -> inactive -- it pauses and keeps its state (the world its episode, the trainer its learner);
- cleanup -> unconfigured -- it drops what configure built (the trainer checkpoints first);
- shutdown -> finalized -- from any state; the work of a clean exit (checkpoint, flush), then the
  process ends.

``autostart`` (default true) configures and activates the node as it starts, so ``ros2 run`` behaves
as a plain node does; a configure error then ends the process with the reason. With
``autostart:=false`` the node waits unconfigured for a lifecycle manager. SIGINT/SIGTERM take the
shutdown transition.
"""

from __future__ import annotations

from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from tdec_sim.ros.plumbing import declare_parameters

AUTOSTART = {"autostart": (True, "configure and activate at start-up; false: wait unconfigured for a lifecycle "
                                 "manager (change_state service)")}


class ManagedNode(LifecycleNode):
    """A lifecycle node whose subclasses fill in ``configure``/``activate``/``deactivate``/``cleanup``/``finish``.

    Everything a subclass creates in ``configure`` (publishers, subscriptions, services, timers) is
    destroyed after its ``cleanup``, so a node can be configured again. A hook that raises fails its
    transition and logs why (rclpy would swallow the exception).
    """

    def __init__(self, node_name: str, **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        self.autostart: bool = declare_parameters(self, AUTOSTART)["autostart"]
        self.configure_error: Exception | None = None
        self.finalized = False
        self._built: set = set()

    # -- what subclasses provide ----------------------------------------------------------------

    def configure(self) -> None:
        """Build what the parameters describe (raise to refuse)."""

    def activate(self) -> None:
        """Start working."""

    def deactivate(self) -> None:
        """Pause, keeping the state."""

    def cleanup(self) -> None:
        """Before what ``configure`` built is destroyed."""

    def finish(self) -> None:
        """The work of a clean exit (shutdown from inactive or active)."""

    # -- lifecycle ------------------------------------------------------------------------------

    @property
    def lifecycle_state(self) -> str:
        """``unconfigured``, ``inactive``, ``active``, ``finalized`` (or a transition state)."""
        return self._state_machine.current_state[1]

    @property
    def is_active(self) -> bool:
        return self.lifecycle_state == "active"

    def _entities(self) -> set:
        return {*self.publishers, *self.subscriptions, *self.services, *self.timers, *self.clients}

    def _destroy_built(self) -> None:
        for entity in self._entities() & self._built:
            if entity in set(self.timers):
                self.destroy_timer(entity)
            elif entity in set(self.publishers):
                self.destroy_publisher(entity)
            elif entity in set(self.subscriptions):
                self.destroy_subscription(entity)
            elif entity in set(self.services):
                self.destroy_service(entity)
            else:
                self.destroy_client(entity)
        self._built = set()

    def _run(self, what: str, hook, failure=TransitionCallbackReturn.FAILURE) -> TransitionCallbackReturn:
        try:
            hook()
        except Exception as exc:
            self.get_logger().error(f"{what} failed: {exc}")
            if what == "configure":
                self.configure_error = exc
            return failure
        return TransitionCallbackReturn.SUCCESS

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        before = self._entities()
        result = self._run("configure", self.configure)
        self._built = self._entities() - before
        if result != TransitionCallbackReturn.SUCCESS:
            self._destroy_built()
        return result

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._run("activate", self.activate)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._run("deactivate", self.deactivate)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        result = self._run("cleanup", self.cleanup)
        self._destroy_built()
        return result

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """``state`` is the state shut down from: undo what it had built, after the exit work."""
        def work() -> None:
            if state.label == "active":
                self.deactivate()
            if state.label in ("active", "inactive"):
                try:
                    self.finish()
                finally:
                    self.cleanup()
                    self._destroy_built()

        result = self._run("shutdown", work, TransitionCallbackReturn.ERROR)
        self.finalized = True
        return result

    # -- in the node's process ------------------------------------------------------------------

    def start(self) -> None:
        """With ``autostart``: configure and activate now; a configure error ends the process with its reason."""
        if not self.autostart:
            self.get_logger().info("autostart:=false: unconfigured, waiting for a lifecycle transition")
            return
        if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            raise self.configure_error or RuntimeError(f"{self.get_name()}: configure failed")
        if self.trigger_activate() != TransitionCallbackReturn.SUCCESS:
            raise RuntimeError(f"{self.get_name()}: activate failed (see the log)")

    def stop(self) -> None:
        """Take the shutdown transition unless the node is finalized already (``run_node``'s exit work)."""
        if not self.finalized and self.lifecycle_state in ("unconfigured", "inactive", "active"):
            self.trigger_shutdown()
