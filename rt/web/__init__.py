"""The web preview: an aiohttp server inside ``dancingbox live/demo --web [HOST:]PORT``.

Modules: :mod:`rt.web.protocol` (the JSON schema of the page's WebSocket and control
requests), :mod:`rt.web.streams` (ZeroMQ streams -> page messages, overlays, occlusion
warnings, stats), :mod:`rt.web.server` (routes, token check, WebSocket, BVH download),
:mod:`rt.web.camera` (phone/browser camera over WebRTC: ``POST /offer``),
:mod:`rt.web.relay_stage` (the capture stage fed by that camera), :mod:`rt.web.tls` (the
self-signed HTTPS option) and :mod:`rt.web.launch` (the flags and the server thread).
The page itself is ``static/`` (three.js vendored from the npm package ``three``).
"""
