"""An OCPP 1.6J central system (CSMS) for the charge point's integration tests.

It uses mobilityhouse's `ocpp` package as an independent implementation that
checks every message against the official OCPP 1.6 JSON schemas, so what our
charge point sends is judged by someone else's reading of the standard.

The test drives it through pipes: one JSON event per line on stdout (the first
one is {"event": "listening", "port": P}), one JSON command per line on stdin:
  {"call": "<Action>", "payload": {...}}   send a CALL to the newest connection
                                           (add "validate": false to send a
                                           payload that breaks the schema)
  {"boot_status": "Accepted"|"Pending"|"Rejected"}
  {"close": true}                          close the newest connection (1000)
  {"quit": true}                           exit 0 (so do stdin EOF and SIGTERM)
Whatever the charge point does wrong is reported as an event, never as an exit code.

Usage: python3 ocpp_csms.py [--boot-status S] [--boot-interval N]
           [--heartbeat-interval N] [--reject-tag TAG ...] [--port P] [--verbose]
           [--tls-cert PEM --tls-key PEM]   (wss://: OCPP security profile 2)
"""

import argparse
import asyncio
import base64
import itertools
import json
import logging
import os
import signal
import ssl
import sys
import threading
import time
import uuid
from datetime import datetime, timezone
from http import HTTPStatus
from urllib.parse import unquote, urlsplit

import websockets
from ocpp.exceptions import OCPPError
from ocpp.messages import Call, CallError, CallResult, unpack, validate_payload
from ocpp.routing import on
from ocpp.v16 import ChargePoint as cp
from ocpp.v16 import call_result
from ocpp.v16.datatypes import IdTagInfo
from ocpp.v16.enums import Action, AuthorizationStatus, DataTransferStatus, RegistrationStatus

SUBPROTOCOL = "ocpp1.6"
CALL_TIMEOUT = 15.0
KNOWN_ACTIONS = {a.value for a in Action}
T0 = time.monotonic()


def emit(event, **fields):
    line = {"event": event, **fields}
    if event != "listening":
        line["t"] = round(time.monotonic() - T0, 3)
    # default=str: error details may hold objects that JSON cannot encode.
    sys.stdout.write(json.dumps(line, default=str) + "\n")
    sys.stdout.flush()


def now_iso():
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


def describe(error):
    return f"{error.code}: {error.description} {json.dumps(error.details, default=str)}"


def cp_id_of(path):
    return unquote(urlsplit(path).path.rstrip("/").rsplit("/", 1)[-1])


def basic_auth_of(headers):
    values = headers.get_all("Authorization")
    if not values or not values[0].lower().startswith("basic "):
        return None
    try:
        return base64.b64decode(values[0][6:].strip(), validate=True).decode("utf-8")
    except ValueError:  # bad base64 or not UTF-8: report it as "no usable auth"
        return None


class State:
    """What outlives a single connection: options, tx counter, newest session."""

    def __init__(self, args):
        self.boot_status = args.boot_status
        self.boot_interval = args.boot_interval
        self.heartbeat_interval = args.heartbeat_interval
        self.reject_tags = set(args.reject_tag)
        self.transaction_ids = itertools.count(1)
        self.current = None


class Session(cp):
    """One charge point connection.

    Incoming CALLs go through the package (routing, schema validation of the
    request and of our answer, CALLERROR on failure). Our own CALLs do NOT use
    `ChargePoint.call()`: we send raw frames and match the answers ourselves,
    because call() cannot send actions it does not know, turns the answer into
    a dataclass (losing the exact wire payload we want to print), swallows
    error codes it does not know, and drops late answers silently. We still
    validate both directions with the package's `validate_payload`.
    """

    def __init__(self, cp_id, connection, state):
        super().__init__(cp_id, connection)
        self.state = state
        self._incoming = {}  # unique id -> Call from the CP we still have to answer
        self._pending = {}  # unique id -> Future for the answer to one of our CALLs
        self._out_lock = asyncio.Lock()  # OCPP-J allows one outstanding CALL

    def _tag_info(self, id_tag):
        rejected = id_tag in self.state.reject_tags
        return IdTagInfo(
            status=AuthorizationStatus.invalid if rejected else AuthorizationStatus.accepted
        )

    @on(Action.boot_notification)
    def on_boot_notification(self, **_):
        status = self.state.boot_status
        interval = (
            self.state.heartbeat_interval
            if status == RegistrationStatus.accepted
            else self.state.boot_interval
        )
        return call_result.BootNotification(
            current_time=now_iso(), interval=interval, status=status
        )

    @on(Action.heartbeat)
    def on_heartbeat(self, **_):
        return call_result.Heartbeat(current_time=now_iso())

    @on(Action.status_notification)
    def on_status_notification(self, **_):
        return call_result.StatusNotification()

    @on(Action.meter_values)
    def on_meter_values(self, **_):
        return call_result.MeterValues()

    @on(Action.data_transfer)
    def on_data_transfer(self, **_):
        return call_result.DataTransfer(status=DataTransferStatus.unknown_vendor_id)

    @on(Action.diagnostics_status_notification)
    def on_diagnostics_status_notification(self, **_):
        return call_result.DiagnosticsStatusNotification()

    @on(Action.firmware_status_notification)
    def on_firmware_status_notification(self, **_):
        return call_result.FirmwareStatusNotification()

    @on(Action.authorize)
    def on_authorize(self, id_tag, **_):
        return call_result.Authorize(id_tag_info=self._tag_info(id_tag))

    @on(Action.start_transaction)
    def on_start_transaction(self, id_tag, **_):
        return call_result.StartTransaction(
            transaction_id=next(self.state.transaction_ids),
            id_tag_info=self._tag_info(id_tag),
        )

    @on(Action.stop_transaction)
    def on_stop_transaction(self, id_tag=None, **_):
        info = IdTagInfo(status=AuthorizationStatus.accepted) if id_tag is not None else None
        return call_result.StopTransaction(id_tag_info=info)

    # -- hooks into the package ------------------------------------------------

    async def route_message(self, raw):
        # Answers to our raw CALLs must not reach the package's response queue
        # (nobody reads it); frames the package would only log are reported.
        try:
            msg = unpack(raw)
            if not isinstance(msg.unique_id, str):
                raise TypeError(f"unique id must be a string, got {msg.unique_id!r}")
        except (OCPPError, TypeError) as e:
            text = describe(e) if isinstance(e, OCPPError) else str(e)
            emit("call_error", cp_id=self.id, action=None, error=text, raw=str(raw))
            return
        if not isinstance(msg, Call):
            future = self._pending.pop(msg.unique_id, None)
            if future is None or future.done():
                emit("call_error", cp_id=self.id, action=None, raw=str(raw),
                     error="answer with an unknown (or timed out) unique id")
            else:
                future.set_result(msg)
            return
        try:
            await super().route_message(raw)
        except Exception as e:  # keep the session alive whatever the CP sends
            emit("call_error", cp_id=self.id, action=msg.action, error=f"InternalError: {e!r}")

    async def _handle_call(self, msg):
        # Remember the request so _send() can print it next to its answer.
        self._incoming[msg.unique_id] = msg
        return await super()._handle_call(msg)

    async def _send(self, message):
        # Every answer (CALLRESULT, or the CALLERROR the package builds for a
        # schema violation / missing handler / exception) leaves through here,
        # which makes it the one place that sees all of them.
        frame = json.loads(message)
        request = self._incoming.pop(frame[1], None) if frame[0] in (3, 4) else None
        if request is not None and frame[0] == 3:
            emit("call", cp_id=self.id, action=request.action,
                 payload=request.payload, answer=frame[2])
        elif request is not None:
            emit("call_error", cp_id=self.id, action=request.action, payload=request.payload,
                 error=f"{frame[2]}: {frame[3]} {json.dumps(frame[4], default=str)}")
        await super()._send(message)

    # -- our own CALLs -----------------------------------------------------------

    async def send_call(self, action, payload, validate=True):
        """Send one CALL; return the fields of the `result` event."""
        check = validate and action in KNOWN_ACTIONS
        async with self._out_lock:
            unique_id = str(uuid.uuid4())
            if check:
                try:
                    await validate_payload(Call(unique_id, action, payload), "1.6")
                except OCPPError as e:
                    return {"error": {"code": "InvalidRequest", "description": describe(e)}}
            future = asyncio.get_running_loop().create_future()
            self._pending[unique_id] = future
            try:
                # Our own encoding: validate_payload may swap floats for Decimals.
                await self._send(json.dumps([2, unique_id, action, payload]))
                reply = await asyncio.wait_for(future, CALL_TIMEOUT)
            except asyncio.TimeoutError:
                return {"error": {"code": "Timeout"}}
            except websockets.ConnectionClosed:
                reply = None
            finally:
                self._pending.pop(unique_id, None)
        if reply is None:
            return {"error": {"code": "ConnectionClosed"}}
        if isinstance(reply, CallError):
            return {"error": {"code": reply.error_code, "description": reply.error_description,
                              "details": reply.error_details}}
        result = {"payload": reply.payload}
        if check:
            try:
                await validate_payload(CallResult(unique_id, reply.payload, action), "1.6")
            except OCPPError as e:
                result["error"] = {"code": "InvalidResponse", "description": describe(e)}
        return result

    def connection_gone(self):
        for future in self._pending.values():
            if not future.done():
                future.set_result(None)


# -- websocket server ------------------------------------------------------------

def check_request(connection, request):
    offered = [p.strip() for h in request.headers.get_all("Sec-WebSocket-Protocol")
               for p in h.split(",")]
    if SUBPROTOCOL not in offered:
        reason = f"subprotocol {SUBPROTOCOL} not offered (offered: {offered})"
    elif not cp_id_of(request.path):
        reason = "no charge point id in the path"
    else:
        return None  # go on with the handshake
    emit("rejected", path=request.path, reason=reason)
    return connection.respond(HTTPStatus.BAD_REQUEST, reason + "\n")


async def serve_connection(ws, state):
    cp_id = cp_id_of(ws.request.path)
    emit("connected", cp_id=cp_id, path=ws.request.path,
         auth=basic_auth_of(ws.request.headers), subprotocol=ws.subprotocol)
    session = Session(cp_id, ws, state)
    state.current = session
    try:
        await session.start()
    except websockets.ConnectionClosed:
        pass
    finally:
        session.connection_gone()
        if state.current is session:
            state.current = None
        emit("disconnected", cp_id=cp_id, code=ws.close_code, reason=ws.close_reason)


# -- stdin commands --------------------------------------------------------------

def read_stdin(loop, queue):
    # A thread instead of connect_read_pipe: it works whatever stdin is (pipe,
    # file, tty). None marks EOF.
    for line in iter(sys.stdin.buffer.readline, b""):
        loop.call_soon_threadsafe(queue.put_nowait, line.decode("utf-8", "replace"))
    loop.call_soon_threadsafe(queue.put_nowait, None)


async def do_call(state, action, payload, validate):
    session = state.current
    if session is None:
        emit("result", action=action, error={"code": "NotConnected"})
        return
    result = await session.send_call(action, payload, validate)
    emit("result", cp_id=session.id, action=action, **result)


async def run_commands(state, queue, tasks):
    """Apply stdin commands in order; return on quit or EOF."""
    while (line := await queue.get()) is not None:
        if not line.strip():
            continue
        try:
            cmd = json.loads(line)
            if not isinstance(cmd, dict):
                raise ValueError("not a JSON object")
        except ValueError as e:
            emit("command_error", line=line.strip(), error=str(e))
            continue
        if isinstance(cmd.get("call"), str):
            # In a task, so quit/EOF/close are not held up by a slow answer;
            # the session lock still sends CALLs one at a time, in order.
            tasks.add(asyncio.ensure_future(do_call(
                state, cmd["call"], cmd.get("payload", {}), cmd.get("validate", True))))
        elif "boot_status" in cmd:
            if cmd["boot_status"] in {s.value for s in RegistrationStatus}:
                state.boot_status = cmd["boot_status"]
            else:
                emit("command_error", line=line.strip(), error="unknown boot_status")
        elif cmd.get("close"):
            if state.current is not None:
                tasks.add(asyncio.ensure_future(state.current._connection.close()))
        elif cmd.get("quit"):
            return
        else:
            emit("command_error", line=line.strip(), error="unknown command")
        tasks.difference_update({t for t in tasks if t.done()})


async def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--boot-status", default="Accepted",
                        choices=[s.value for s in RegistrationStatus])
    parser.add_argument("--boot-interval", type=int, default=300)
    parser.add_argument("--heartbeat-interval", type=int, default=300)
    parser.add_argument("--reject-tag", nargs="*", action="extend", default=[])
    parser.add_argument("--port", type=int, default=0)
    parser.add_argument("--verbose", action="store_true", help="log every frame to stderr")
    parser.add_argument("--tls-cert", help="serve wss:// with this PEM certificate chain")
    parser.add_argument("--tls-key", help="the PEM private key of --tls-cert")
    args = parser.parse_args()
    tls = None
    if args.tls_cert:
        # Security profile 2: TLS on the server side only, the charge point's basic
        # auth inside it.
        tls = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
        tls.load_cert_chain(args.tls_cert, args.tls_key)
    # Errors are already reported as events; the package's tracebacks would
    # only bury the interesting part of stderr.
    logging.basicConfig(stream=sys.stderr, level=logging.INFO if args.verbose else logging.WARNING)
    logging.getLogger("ocpp").setLevel(logging.INFO if args.verbose else logging.CRITICAL)

    state = State(args)
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)

    server = await websockets.serve(
        lambda ws: serve_connection(ws, state), "127.0.0.1", args.port,
        subprotocols=[SUBPROTOCOL], process_request=check_request, ssl=tls)
    emit("listening", port=server.sockets[0].getsockname()[1],
         scheme="wss" if tls else "ws")

    queue, tasks = asyncio.Queue(), set()
    threading.Thread(target=read_stdin, args=(loop, queue), daemon=True).start()
    commands = asyncio.ensure_future(run_commands(state, queue, tasks))
    stopped = asyncio.ensure_future(stop.wait())
    await asyncio.wait([commands, stopped], return_when=asyncio.FIRST_COMPLETED)

    server.close()  # also closes open connections (1001 going away)
    try:
        await asyncio.wait_for(server.wait_closed(), 3)
    except asyncio.TimeoutError:
        pass


if __name__ == "__main__":
    asyncio.run(main())
    sys.stdout.flush()
    # os._exit: the stdin thread may still sit in readline(), and interpreter
    # shutdown can abort on the stdin buffer lock it holds.
    os._exit(0)
