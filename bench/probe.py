"""The benches' own rclpy node: a context of its own, spun on a daemon thread.

``bench_cpu``, ``bench_pairs``, ``bench_startup`` and ``bench_cell`` each play
a part of the cell (planner, robot, client) from the bench process. Their
harnesses derive from :class:`ProbeNode`, create their entities on
``self.node`` and then call :meth:`ProbeNode.start_spinning`. Not a module of
the product: it is imported by bench scripts run from this folder.
"""

from __future__ import annotations

import threading
from typing import Any


class ProbeNode:
    """An rclpy node on its own context, spun by a SingleThreadedExecutor on a thread.

    Parameters
    ----------
    name : str
        The node's name.
    domain : int, optional
        ROS_DOMAIN_ID of the context; default: the environment's.
    """

    def __init__(self, name: str, domain: int | None = None) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.rclpy = rclpy
        self.context = rclpy.Context()
        extra: dict[str, Any] = {} if domain is None else {'domain_id': domain}
        rclpy.init(context=self.context,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO, **extra)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)

    def start_spinning(self) -> None:
        """Spin the node on its thread until :meth:`close` (call once its entities exist)."""
        self._thread.start()

    def _spin(self) -> None:
        try:
            while self.context.ok():
                self.executor.spin_once(timeout_sec=0.05)
        except Exception:  # the context shut down underneath
            pass

    def close(self) -> None:
        """Destroy the node, shut its context down and wait for the spin thread."""
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)
        if self._thread.ident is not None:
            self._thread.join(2.0)
