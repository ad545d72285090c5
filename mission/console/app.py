"""The console's web application (Starlette, served by uvicorn): the page and its scripts from
``static/``, a JSON API over ``ConsoleLink``, and the live updates as server-sent events.

Every ``/api`` request but the login needs a session (401 without one); one that changes
something needs the session's CSRF token in ``X-CSRF-Token`` (403 without it) and a role that may
take the action (403, ``access.allowed``). Every answer carries a Content-Security-Policy with no
inline script, refuses framing and sniffing."""

from __future__ import annotations

import asyncio
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.middleware import Middleware
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response, StreamingResponse
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

from mission.console import access
from mission.console.sessions import SESSION_S, Sessions, csrf_ok
from mission.console.users import add_user, check_password, read_users, remove_user
from mission.errors import ConfigError, PlanningError, RequestError, StateError, UsageError

STATIC = Path(__file__).parent / "static"
COOKIE = "patrol_console"
BUILT_WAIT_S = 180.0  # a report, an audit or a record part is built or read on request: seconds, more on a busy host (the page waits, not fails)
TICK_S = 0.2  # the live events: robots' positions sent this often when they moved
log = logging.getLogger("patrol.console")
HEADERS = {
    "Content-Security-Policy": "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data: blob:; "
                               "connect-src 'self'; font-src 'self'; object-src 'none'; base-uri 'none'; form-action 'self'; "
                               "frame-ancestors 'none'",
    "X-Frame-Options": "DENY",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
}
REPORT_CSP = "default-src 'none'; img-src 'self'; style-src 'unsafe-inline'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'"
# (the patrol report: its own inline stylesheet, and no script at all)
MEDIA = {"report.html": "text/html; charset=utf-8", "report.pdf": "application/pdf", "results.csv": "text/csv; charset=utf-8",
         "map.png": "image/png", "trends.png": "image/png"}
REFUSED = (RequestError, PlanningError, StateError, ConfigError, UsageError)


@dataclass
class Console:
    link: object  # mission.console.link.ConsoleLink
    users_file: Path
    secure: bool = False  # served over TLS: the cookie is Secure
    clock: object = time.time

    def __post_init__(self):
        self.sessions = Sessions()
        self.users = read_users(self.users_file)


def _safe(name: str) -> str:
    return "".join(c if c.isascii() and (c.isalnum() or c in "-_.") else "_" for c in name)[:100]


def _error(status: int, text: str) -> JSONResponse:
    return JSONResponse({"error": text}, status_code=status)


async def _body(request: Request):
    try:
        return await request.json()
    except ValueError:
        raise RequestError("the request must be JSON") from None


def _session(request: Request):
    console = request.app.state.console
    return console, console.sessions.get(request.cookies.get(COOKIE), console.clock())


def guarded(action: str, changes: bool = False):
    """A handler ``(request, console, session)`` behind the session, CSRF and role checks (see the
    module docstring); what the service or the request refuses is answered with its reason."""
    def wrap(handler):
        async def endpoint(request: Request):
            console, s = _session(request)
            if s is None:
                return _error(401, "not logged in")
            if changes and not csrf_ok(s, request.headers.get("x-csrf-token")):
                return _error(403, "the request carries no valid CSRF token (reload the page)")
            if not access.allowed(s.role, action):
                return _error(403, f"a {s.role} may not {action}")
            try:
                return await handler(request, console, s)
            except REFUSED as exc:
                return _error(400 if not isinstance(exc, (PlanningError, StateError)) else 409, str(exc))
        return endpoint
    return wrap


def _me(console: Console, s) -> dict:
    return {"user": s.user, "role": s.role, "csrf": s.csrf, "abilities": access.abilities(s.role),
            "mode": "site" if console.link.site else "control-room", "site": console.link.site}


def _users(console: Console) -> JSONResponse:
    return JSONResponse({"users": [{"name": n, "role": u["role"]} for n, u in sorted(console.users.items())]})


async def index(request: Request):
    return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})


async def login(request: Request):
    console = request.app.state.console
    try:
        body = await request.json()
    except ValueError:
        body = None
    if not isinstance(body, dict) or not isinstance(body.get("user"), str) or not isinstance(body.get("password"), str):
        return _error(400, "give user and password")
    user, password = body["user"][:64], body["password"][:1024]
    wait = console.sessions.wait_s(user, console.clock())
    if wait > 0:
        return JSONResponse({"error": f"too many failed logins for {user}: try again in {wait:.0f} s"}, status_code=429,
                            headers={"Retry-After": str(int(wait) + 1)})
    role = await run_in_threadpool(check_password, console.users, user, password)
    if role is None:
        console.sessions.failed(user, console.clock())
        log.warning("console: failed login for %r", user)
        return _error(401, "wrong user name or password")
    token, s = console.sessions.open(user, role, console.clock())
    log.info("console: %s logged in (%s)", user, role)
    resp = JSONResponse(_me(console, s))
    resp.set_cookie(COOKIE, token, max_age=int(SESSION_S), httponly=True, samesite="strict", secure=console.secure, path="/")
    return resp


async def me(request: Request):
    console, s = _session(request)
    return JSONResponse(_me(console, s)) if s is not None else _error(401, "not logged in")


async def logout(request: Request):
    console, s = _session(request)
    if s is not None and csrf_ok(s, request.headers.get("x-csrf-token")):
        console.sessions.close(request.cookies.get(COOKIE))
        log.info("console: %s logged out", s.user)
    resp = JSONResponse({"ok": True})
    resp.delete_cookie(COOKIE, path="/")
    return resp


@guarded(access.VIEW)
async def sites(request: Request, console: Console, s):
    return JSONResponse({"sites": await run_in_threadpool(console.link.sites)})


def ask(what: str, **args):
    """A handler asking the site's console queryable ``what``, with ``args`` (its keys) from the
    path's parameters (their names): a document, or a picture or a file."""
    async def handler(request: Request, console: Console, s):
        extra = {k: request.path_params[v] for k, v in args.items()}
        wait = max(console.link.timeout, BUILT_WAIT_S) if what in ("report", "record", "audit") else None
        got = await run_in_threadpool(console.link.ask, request.path_params["site"], what, wait, **extra)
        if not isinstance(got, bytes):
            return JSONResponse(got)
        if what == "record":
            return Response(got, media_type="application/octet-stream", headers={
                "Content-Disposition": f'attachment; filename="{_safe(extra["mission"])}-part{extra["part"]}.mcap"'})
        name = extra.get("file", "map.png")
        headers = {"Cache-Control": "private, max-age=60"}
        if request.query_params.get("download"):
            headers["Content-Disposition"] = f'attachment; filename="{_safe(extra["mission"])}-{name}"'
        if name == "report.html":
            headers["Content-Security-Policy"] = REPORT_CSP
        return Response(got, media_type=MEDIA[name], headers=headers)
    return guarded(access.VIEW)(handler)


@guarded(access.VIEW)
async def live(request: Request, console: Console, s):
    site = request.path_params["site"]
    doc = await run_in_threadpool(console.link.live_of, site)
    return JSONResponse(doc | {"routes": console.link.routes_of(site), "positions": console.link.robots_at(site)})


@guarded(access.VIEW)
async def events(request: Request, console: Console, s):
    """Server-sent events while the session lasts: ``positions`` when a robot reported, ``live``
    when what moves was asked again, ``routes`` when the routes changed."""
    site = request.path_params["site"]
    await run_in_threadpool(console.link.namespace, site)
    token = request.cookies.get(COOKIE)

    async def stream():
        seen, live_at, routes_at = -1, None, None
        yield "retry: 2000\n\n"
        while console.sessions.get(token, console.clock()) is not None:
            if await request.is_disconnected():
                return
            version = console.link.version
            if version != seen:
                seen = version
                yield f"event: positions\ndata: {json.dumps(console.link.robots_at(site))}\n\n"
            got = console.link.live.get(site)
            console.link.followed[site] = time.monotonic()
            if got is not None and got[1] != live_at:
                live_at = got[1]
                yield f"event: live\ndata: {json.dumps(got[0])}\n\n"
            routes = console.link.routes.get(site)
            if routes is not None and routes[1] != routes_at:
                routes_at = routes[1]
                yield f"event: routes\ndata: {json.dumps(routes[0]['routes'])}\n\n"
            await asyncio.sleep(TICK_S)

    return StreamingResponse(stream(), media_type="text/event-stream", headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"})


def act(action: str):
    """A handler for an operator's ``action``, sent to the site's service in the user's name."""
    async def handler(request: Request, console: Console, s):
        site = request.path_params["site"]
        which, req = access.service_request(action, await _body(request), s.user)
        if which == "missions":
            req["timeout_s"] = console.link.timeout
        reply = await run_in_threadpool(console.link.request, site, which, req)
        log.info("console: %s: %s on %s", s.user, action, site)
        console.link.live.pop(site, None)  # (what moves is asked again at once)
        return JSONResponse(reply)
    return guarded(action, changes=True)(handler)


@guarded(access.VIEW)
async def schedule(request: Request, console: Console, s):
    """The site's schedule as its service keeps it (mission.service.calendar)."""
    return JSONResponse(await run_in_threadpool(console.link.request, request.path_params["site"], "schedule", {}))


@guarded("users")
async def users(request: Request, console: Console, s):
    return _users(console)


@guarded("users", changes=True)
async def user_change(request: Request, console: Console, s):
    body = await _body(request)
    if not isinstance(body, dict) or not isinstance(body.get("name"), str):
        raise RequestError("give the user's name")
    name = body["name"]
    if body.get("remove"):
        if name == s.user:
            raise RequestError("you cannot remove yourself")
        await run_in_threadpool(remove_user, console.users_file, name)
    else:
        await run_in_threadpool(add_user, console.users_file, name, body.get("role", ""), str(body.get("password", "")))
    console.users = read_users(console.users_file)
    console.sessions.drop_user(name)
    log.info("console: %s %s user %s", s.user, "removed" if body.get("remove") else "set", name)
    return _users(console)


SITE = "/api/site/{site}"
ROUTES = [
    Route("/", index), Route("/api/login", login, methods=["POST"]), Route("/api/logout", logout, methods=["POST"]),
    Route("/api/me", me), Route("/api/sites", sites), Route("/api/users", users), Route("/api/users", user_change, methods=["POST"]),
    Route(SITE, ask("site")), Route(SITE + "/map.png", ask("map")), Route(SITE + "/live", live), Route(SITE + "/events", events),
    Route(SITE + "/findings", ask("findings")), Route(SITE + "/missions", ask("missions")),
    Route(SITE + "/point/{point}", ask("point", id="point")),
    Route(SITE + "/report/{mission}/{file}", ask("report", mission="mission", file="file")),
    Route(SITE + "/record/{mission}/{part:int}", ask("record", mission="mission", part="part")),
    Route(SITE + "/audit/{mission}", ask("audit", mission="mission")),
    Route(SITE + "/schedule", schedule),
    *[Route(SITE + f"/{a}", act(a), methods=["POST"]) for a in (*access.ACT, "switch")],
    Mount("/static", StaticFiles(directory=STATIC)),
]


def build_app(console: Console) -> Starlette:
    """The application of ``console`` (see the module docstring)."""
    app = Starlette(routes=ROUTES, middleware=[Middleware(_Headers)])
    app.state.console = console
    return app


class _Headers:
    """Every answer with ``HEADERS``; the API's never cached unless it says so."""

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        api = scope["path"].startswith("/api/")

        async def sending(message):
            if message["type"] == "http.response.start":
                have = {k.lower() for k, _v in message.get("headers", [])}
                extra = [(k.lower().encode(), v.encode()) for k, v in HEADERS.items() if k.lower().encode() not in have]
                if api and b"cache-control" not in have:
                    extra.append((b"cache-control", b"no-store"))
                message = {**message, "headers": [*message.get("headers", []), *extra]}
            await send(message)

        await self.app(scope, receive, sending)
