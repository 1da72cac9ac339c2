"""Every route of the web app, found from its router (so a route added later cannot slip
through), refuses a request without the session token; only the page and its static files
are open."""

from __future__ import annotations

from aiohttp import web as aioweb

OPEN = {"/"}  # the page itself (it carries the token to the browser); /static/ is files only


async def test_every_route_but_the_page_and_static_files_needs_the_token(web) -> None:  # noqa: ANN001
    client, _ = web
    checked = []
    for route in client.server.app.router.routes():
        info = route.resource.get_info() if route.resource is not None else {}
        path = info.get("path") or info.get("formatter") or info.get("prefix")
        if route.method == "HEAD" or path in OPEN or isinstance(
                route.resource, aioweb.StaticResource):
            continue
        for headers in ({}, {"X-Dancingbox-Token": "wrong"}):
            r = await client.request(route.method, path, headers=headers, data=b"{}")
            assert r.status == 403, (route.method, path, headers, r.status)
        checked.append((route.method, path))
    assert len(checked) >= 5, checked  # /ws, /api/control, /api/state, /api/bvh, /offer


async def test_static_files_cannot_escape_their_folder(web) -> None:  # noqa: ANN001
    client, _ = web
    for path in ("/static/../server.py", "/static/%2e%2e/server.py",
                 "/static/..%2fserver.py", "/static/vendor/../../launch.py"):
        r = await client.get(path)
        assert r.status in (403, 404), (path, r.status)
        assert "def make_app" not in await r.text() and "parse_web_address" not in await r.text()
