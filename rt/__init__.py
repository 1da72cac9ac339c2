"""dancingbox runtime: the live process graph and its commands.

Stages (:mod:`rt.stages`, one OS process each, the :mod:`rt.worker` contract, run by
:mod:`rt.runner`) talk over ZeroMQ (:mod:`rt.transport`: newest-wins inputs, drop counts,
loopback by default, CURVE for remote links) with the messages of :mod:`rt.messages`. The
:mod:`rt.supervisor` starts the graph (:mod:`rt.graph`, :mod:`rt.config`), restarts crashed
stages, carries UI control (:mod:`rt.control`) and reports latency (:mod:`rt.latency`).
Sessions are recorded crash-safely (:mod:`rt.recording`) and replayed offline through the same
stage code (:mod:`rt.offline`). Commands: :mod:`rt.demo`, :mod:`rt.live`, :mod:`rt.process`.
"""
