"""Publishers: the skeleton stream to the outside world, one module per protocol.

:mod:`rt.publishers.osc` (OSC 1.0 encoder), :mod:`rt.publishers.vmc` (VMC protocol over UDP
for game engines, at the receiver's rate via :mod:`rt.publishers.pose_clock`) and
:mod:`rt.publishers.zmq_api` (the versioned ZeroMQ PUB API for custom clients). The publish
stage (:mod:`rt.stages.publish_stage`) owns them: ``send(SkeletonFrame)`` per frame and
``close()`` at the end.
"""
