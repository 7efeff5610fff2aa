"""`sarl console`: the operator's web page over a :class:`~.session.ConsoleSession`, served on 127.0.0.1.

FastAPI (already a dependency: ``serve-vlm``, ``serve-vla``) and uvicorn; the page is one static HTML
file (``page.html``) that polls ``/api/state`` and the camera frame and posts the operator's actions.
The same HTTP API is what a scripted operator uses (``tests/test_console.py``). Endpoints:

- ``GET /``: the page; ``GET /api/state``: the session as JSON; ``GET /api/frame.png``: the scene camera.
- ``POST /api/prompt`` ``{"text": ...}``: one decision under that prompt ("reset to home" is a prompt too).
- ``POST /api/label`` ``{"success": bool, "stages": {...}}``: the episode's verdict; it ends there.
- ``POST /api/reset``: abandon the episode. ``POST /api/pause`` / ``/api/resume``.
- ``POST /api/record`` ``{"on": bool}``; ``POST /api/save`` ``{"path": optional}``: the demo directory.

With ``run=DIR`` the page watches a training run instead (:class:`~.session.RunWatcher`): ``/api/state``
is its curve, last decisions and pending label request; ``/api/label`` answers that request; pause and
resume hold the run before its next decision; the endpoints that drive an env answer 409.

A request the session cannot do now answers 409 with ``{"error": message}``; a malformed one 400.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI, Request  # module level: the endpoints' annotations resolve here (postponed annotations)
from fastapi.responses import HTMLResponse, JSONResponse, Response
from omegaconf import DictConfig

PAGE = Path(__file__).with_name("page.html")


def make_app(session):
    from .session import ConsoleError

    app = FastAPI(title="sarl console")

    def act(fn, *args):
        try:
            return JSONResponse(fn(*args))
        except ConsoleError as err:
            return JSONResponse({"error": str(err)}, status_code=409)

    def driving(name: str):
        """A session method that drives an env (not there when watching a run)."""
        fn = getattr(session, name, None)
        if fn is None:
            raise ConsoleError("watching a run: the console does not drive its env (the run does)")
        return fn

    async def body(request: Request) -> dict:
        # JSON only: a cross-site page can send a "simple" text/plain POST to 127.0.0.1, not an application/json one
        if not request.headers.get("content-type", "").split(";")[0].strip() == "application/json":
            raise ValueError("send the request as JSON (Content-Type: application/json)")
        try:
            data = await request.json()
        except ValueError:
            data = None
        if not isinstance(data, dict):
            raise ValueError("the request body must be a JSON object")
        return data

    def bad(err: Exception):
        return JSONResponse({"error": str(err)}, status_code=400)

    @app.get("/", response_class=HTMLResponse)
    def page():
        return HTMLResponse(PAGE.read_text())

    @app.get("/healthz")
    def healthz():
        return Response("ok", media_type="text/plain")

    @app.get("/api/state")
    def state():
        return JSONResponse(session.state())

    @app.get("/api/frame.png")
    def frame():
        try:
            return Response(driving("frame_png")(), media_type="image/png", headers={"Cache-Control": "no-store"})
        except ConsoleError as err:
            return JSONResponse({"error": str(err)}, status_code=409)

    @app.post("/api/prompt")
    async def prompt(request: Request):
        try:
            text = (await body(request)).get("text")
            if not isinstance(text, str):
                raise ValueError('send {"text": "<prompt>"}')
        except ValueError as err:
            return bad(err)
        return await threaded(lambda: driving("send")(text))

    @app.post("/api/label")
    async def label(request: Request):
        try:
            data = await body(request)
            if not isinstance(data.get("success"), bool):
                raise ValueError('send {"success": true|false}')
            stages = data.get("stages") or {}
            if not isinstance(stages, dict) or not all(isinstance(v, bool) for v in stages.values()):
                raise ValueError('"stages" must map stage names to true|false')
        except ValueError as err:
            return bad(err)
        return await threaded(session.label, data["success"], stages)

    async def threaded(fn, *args):
        """A session call that may wait for the env, off the event loop (the page keeps being answered)."""
        from starlette.concurrency import run_in_threadpool

        try:
            return JSONResponse(await run_in_threadpool(fn, *args))
        except ConsoleError as err:
            return JSONResponse({"error": str(err)}, status_code=409)

    async def json_only(request: Request):
        try:
            await body(request)
        except ValueError as err:
            return bad(err)
        return None

    @app.post("/api/reset")
    async def reset(request: Request):
        return await json_only(request) or await threaded(lambda: driving("reset")())

    @app.post("/api/pause")
    async def pause(request: Request):
        return await json_only(request) or act(session.set_paused, True)

    @app.post("/api/resume")
    async def resume(request: Request):
        return await json_only(request) or act(session.set_paused, False)

    @app.post("/api/record")
    async def record(request: Request):
        try:
            on = (await body(request)).get("on")
            if not isinstance(on, bool):
                raise ValueError('send {"on": true|false}')
        except ValueError as err:
            return bad(err)
        return await threaded(lambda: driving("set_recording")(on))

    @app.post("/api/save")
    async def save(request: Request):
        try:
            path = (await body(request)).get("path")
        except ValueError as err:
            return bad(err)
        return await threaded(lambda: driving("save")(path))

    return app


def run(cfg: DictConfig) -> dict:
    """What the CLI calls: serve the console until interrupted; then ``<out>/summary.json``."""
    import uvicorn

    from ..utils.lifecycle import stop_signals_end_the_block
    from ..utils.outputs import write_summary
    from .session import ConsoleSession

    if cfg.get("run"):
        return watch(cfg)
    session = ConsoleSession(cfg)
    try:
        app = make_app(session)
        print(f"sarl console: {cfg.task} on http://{cfg.host}:{cfg.port}/", flush=True)
        with stop_signals_end_the_block():
            uvicorn.run(app, host=str(cfg.host), port=int(cfg.port), log_level=str(cfg.log_level))
        st = session.state()
    finally:
        session.close()
    summary = {
        "command": "console",
        "task": str(cfg.task),
        "method": None,
        "seed": int(cfg.seed),
        "final_success_rate": None,
        "episodes": st["labelled"],
        "evals": [],
        "labelled": st["labelled"],
        "recorded": st["recorded"],
        "recorded_successes": st["recorded_successes"],
        "retries": st["retries"],
        "demos": st["saved_to"],
        "episode_log": session.episodes,
    }
    write_summary(Path(cfg.out), summary)
    return summary


def watch(cfg: DictConfig) -> dict:
    """``sarl console run=DIR``: the page over a training run's files (:class:`~.session.RunWatcher`)."""
    import uvicorn

    from ..utils.lifecycle import stop_signals_end_the_block
    from ..utils.outputs import write_summary
    from .session import ConsoleError, RunWatcher

    try:
        watcher = RunWatcher(cfg.run)
    except ConsoleError as err:
        from ..configs.checks import ConfigError

        raise ConfigError(str(err)) from err
    print(f"sarl console: watching {cfg.run} on http://{cfg.host}:{cfg.port}/", flush=True)
    with stop_signals_end_the_block():
        uvicorn.run(make_app(watcher), host=str(cfg.host), port=int(cfg.port), log_level=str(cfg.log_level))
    st = watcher.state()
    summary = {
        "command": "console",
        "task": st["task"],
        "method": st["method"],
        "seed": int(cfg.seed),
        "final_success_rate": None,
    }
    write_summary(Path(cfg.out), {**summary, "episodes": len(st["episodes"]), "evals": st["evals"], "watched": str(cfg.run)})
    return summary
