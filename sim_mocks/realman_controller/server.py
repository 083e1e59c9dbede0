"""The mock Realman controller process: vendor JSON over TCP, the UDP state push, a MuJoCo arm in real time.

Threads: one accepts TCP clients, one per client reads ``\\r\\n``-framed JSON and answers through `ControllerModel`,
one steps the SimWorld at its timestep against `time.monotonic()` (set-points, gripper, physics) and sends the UDP
push every ``cycle`` x 5 ms, and, with a zenoh endpoint, one renders and publishes camera frames (FramePublisher)
and one publishes the simulator's object / TCP poses (SimStatePublisher). The runtime reaches the sim scene only
through these: the controller's sockets and the network camera.

With --charuco-board the scene is sim_mocks/charuco_in_scene.py's: the calibration board rigid on the hand, facing
the camera at home (what cogact-calibrate --robot realman_sim calibrates against).

Pacing: the physics thread sleeps until each step is due; with ``--realtime`` it spins for the last millisecond
instead of sleeping through it (tighter step and push timing, at the cost of a busy CPU). If it falls more than
0.2 s behind (an overloaded machine) it drops the backlog instead of fast-forwarding, and counts it.
"""

from __future__ import annotations

import argparse
import errno
import json
import signal
import socket
import sys
import threading
import time

from drivers.realman import wire
from sim_mocks.realman_controller.controller import PUSH_UNIT_S, ControllerModel
from sim_mocks.realman_controller.faults import Faults

SPIN_S = 0.001


class PortInUse(RuntimeError):
    pass


class ClientConn:
    def __init__(self, sock: socket.socket, addr) -> None:
        self.sock, self.addr = sock, addr
        self._lock = threading.Lock()
        self.alive = True

    def send(self, msg: dict | bytes) -> None:
        data = msg if isinstance(msg, bytes) else wire.encode(msg)
        with self._lock:
            if not self.alive:
                return
            try:
                self.sock.sendall(data)
            except OSError:
                self.alive = False

    def close(self) -> None:
        with self._lock:
            self.alive = False
            try:
                self.sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            self.sock.close()


def bind_tcp(host: str, port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        s.bind((host, port))
    except OSError as e:
        s.close()
        if e.errno == errno.EADDRINUSE:
            raise PortInUse(f"TCP port {host}:{port} is already in use (another controller or mock running?)") from None
        raise
    s.listen(8)
    return s


class MockRealmanServer:
    def __init__(self, world, model: ControllerModel, faults: Faults, listen: socket.socket, host: str,
                 realtime: bool = False, inject_after: int | None = None, inject_code: int = 0,
                 push_source_port: int = 0) -> None:
        self.world, self.model, self.faults = world, model, faults
        self._listen = listen
        self.host = host
        self.port = int(listen.getsockname()[1])
        self.realtime = realtime
        # the push leaves from one known socket (host:push_source_port, 0 = a free port): the driver accepts the
        # state only from the controller's address and this port (READY line: push_src=PORT)
        self._udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._udp.bind((host, int(push_source_port)))
        except OSError as e:
            self._udp.close()
            raise PortInUse(f"UDP push source port {host}:{push_source_port} is not available ({e})") from None
        self.push_source_port = int(self._udp.getsockname()[1])
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._clients: list[ClientConn] = []
        self._commands_total = 0
        self._inject_after, self._inject_code = inject_after, inject_code
        self.lag_resyncs = 0
        self.pushes = 0

    def start(self) -> None:
        for target, name in ((self._accept_loop, "accept"), (self._physics_loop, "physics")):
            t = threading.Thread(target=target, name=f"mock-realman-{name}", daemon=True)
            t.start()
            self._threads.append(t)

    def stop(self) -> None:
        self._stop.set()
        for c in list(self._clients):
            c.close()
        self._listen.close()
        for t in self._threads:
            t.join(timeout=2.0)
        self._udp.close()

    # ------------------------------------------------------------------------------------------------ TCP
    def _accept_loop(self) -> None:
        self._listen.settimeout(0.2)
        while not self._stop.is_set():
            try:
                sock, addr = self._listen.accept()
            except socket.timeout:
                continue
            except OSError:
                return
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn = ClientConn(sock, addr)
            self._clients.append(conn)
            if self.model.push.get("ip") in ("", None):
                self.model.push["ip"] = addr[0]
            t = threading.Thread(target=self._client_loop, args=(conn,), name=f"mock-realman-client{addr}",
                                 daemon=True)
            t.start()

    def _client_loop(self, conn: ClientConn) -> None:
        reader = wire.LineReader()
        try:
            while not self._stop.is_set() and conn.alive:
                try:
                    chunk = conn.sock.recv(65536)
                except OSError:
                    break
                if not chunk:
                    break
                if self.faults.hang:
                    continue
                for msg in reader.feed(chunk):
                    if not self._serve_one(conn, msg):
                        return
        finally:
            conn.close()
            if conn in self._clients:
                self._clients.remove(conn)

    def _serve_one(self, conn: ClientConn, msg) -> bool:
        """Answer one message; False when the connection was dropped (fault injection)."""
        now = time.monotonic()
        if isinstance(msg, wire.BadLine):
            conn.send({"state": "command_error", "error": f"malformed JSON ({msg.reason})"})
            return True
        name = msg.get("command")
        self._commands_total += 1
        if self._inject_after is not None and self._commands_total >= self._inject_after:
            self.model.raise_error(self._inject_code, now)
            self._inject_after = None
        if name == "mock_fault":
            try:
                self.faults.apply(msg)
                code = self.faults.take_error()
                if code:
                    self.model.raise_error(code, now)
                conn.send({"command": "mock_fault", "set_state": True})
            except ValueError as e:
                conn.send({"command": "mock_fault", "set_state": False, "error": str(e)})
            return True
        replies = self.model.handle(msg, conn, now)
        if isinstance(name, str) and replies and self.faults.swallow(name):
            replies = []
        for r in replies:
            if self.faults.take_malformed():
                conn.send(json.dumps(r).encode()[:-3] + b"\r\n")  # truncated: not valid JSON
            else:
                conn.send(r)
        with self.faults.lock:
            if self.faults.drop_after is not None:
                self.faults.drop_after -= 1
                drop = self.faults.drop_after <= 0
                if drop:
                    self.faults.drop_after = None
            else:
                drop = False
        if drop:
            conn.close()
            return False
        return True

    # ------------------------------------------------------------------------------------------------ physics + push
    def _sleep_until(self, t: float) -> None:
        while True:
            left = t - time.monotonic()
            if left <= 0:
                return
            if self.realtime and left <= SPIN_S:
                continue
            time.sleep(left - SPIN_S if self.realtime else left)

    def _physics_loop(self) -> None:
        dt = self.world.timestep
        t0 = time.monotonic()
        k = 0
        next_push = t0
        while not self._stop.is_set():
            due = t0 + k * dt
            self._sleep_until(due)
            now = time.monotonic()
            if now - due > 0.2:
                t0, k, due = now, 0, now
                self.lag_resyncs += 1
            notes = self.model.tick(due, dt)
            self.world.step(1)
            k += 1
            for client, msg in notes:
                if isinstance(client, ClientConn) and not self.faults.hang:
                    client.send(msg)
            if now >= next_push:
                period = PUSH_UNIT_S * int(self.model.push["cycle"])
                self._push_once()
                next_push += period
                if now - next_push > period:
                    next_push = now + period

    def _push_once(self) -> None:
        cfg = self.model.push
        if not cfg.get("enable", True) or self.faults.freeze_push or self.faults.hang or not cfg.get("ip"):
            return
        data = json.dumps(self.model.push_datagram(), separators=(",", ":")).encode()
        try:
            self._udp.sendto(data, (cfg["ip"], int(cfg["port"])))
            self.pushes += 1
        except OSError:
            pass


# ---------------------------------------------------------------------------------------------------- zenoh side
class ScenePublishers:
    """Camera frames (FramePublisher) and simulator state (SimStatePublisher) over zenoh, each on its own thread."""

    def __init__(self, world, listen: list[str], connect: list[str], camera_key: str, state_key: str,
                 size: tuple[int, int] | None, camera_hz: float, state_hz: float, task: str | None) -> None:
        from drivers.cameras.network import FramePublisher  # zenoh: only with --zenoh-listen
        from runtime.zenoh_session import open_session  # zenoh: only with --zenoh-listen
        from sim_mocks.sim_state import SimStatePublisher  # zenoh: only with --zenoh-listen

        self.world = world
        self.session = open_session(listen=listen, connect=connect)
        self.size = size
        self.camera_hz, self.state_hz = camera_hz, state_hz
        self.frames = None
        if size is not None:
            self.frames = FramePublisher(self.session, camera_key, world.camera_intrinsics(*size),
                                         serial=f"{world.scene_name}:{world.camera_name}")
        self.state = SimStatePublisher(self.session, state_key)
        self.checker = None
        if task:
            from sim_mocks.tasks import TaskChecker  # zenoh: only with --zenoh-listen

            self.checker = TaskChecker(world, task)
        self._stop = threading.Event()
        self._threads = []

    def start(self) -> None:
        loops = [self._state_loop] + ([self._camera_loop] if self.frames is not None else [])
        for loop in loops:
            t = threading.Thread(target=loop, name=f"mock-realman-{loop.__name__}", daemon=True)
            t.start()
            self._threads.append(t)

    def _paced(self, hz: float, body) -> None:
        period = 1.0 / hz
        nxt = time.monotonic()
        while not self._stop.is_set():
            body()
            nxt += period
            left = nxt - time.monotonic()
            if left > 0:
                self._stop.wait(left)
            else:
                nxt = time.monotonic()

    def _camera_loop(self) -> None:
        w, h = self.size

        def one() -> None:
            t = time.monotonic()
            img = self.world.render(width=w, height=h)
            self.frames.publish(img, t)

        self._paced(self.camera_hz, one)

    def _state_loop(self) -> None:
        def one() -> None:
            w = self.world
            with w.lock:
                t = time.monotonic()
                objects, tcp, grip, q = w.object_poses(), w.tcp_pose(), w.gripper_opening(), w.joint_positions()
                extra = {"scene": w.scene_name, "seed": w.seed, "sim_time": float(w.time)}
                if self.checker is not None:
                    st = self.checker.status()
                    extra["success"] = {self.checker.task.instruction: st.success}
                    extra["detail"] = st.detail
            self.state.publish(objects, tcp, grip, q, t, extra)

        self._paced(self.state_hz, one)

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=3.0)
        if self.frames is not None:
            self.frames.close()
        self.state.close()
        self.session.close()


# ---------------------------------------------------------------------------------------------------- CLI
def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"camera size must look like 640x480, got {text!r}") from None
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"camera size must be positive, got {text!r}")
    return w, h


def _code(text: str) -> int:
    return int(text, 0)


def _board(text: str):
    from sim_mocks.charuco_in_scene import board_argument  # cv2 and MuJoCo: only when the option is given

    return board_argument(text)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sim_mocks.realman_controller",
                                description="Mock Realman RM75-B controller (vendor JSON over TCP + UDP push) "
                                            "backed by a MuJoCo scene.")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (loopback by default)")
    p.add_argument("--port", type=int, default=8080, help="TCP port (0 = any free port; see the READY line)")
    p.add_argument("--udp-port", type=int, default=8089, help="default UDP push destination port")
    p.add_argument("--udp-ip", default="127.0.0.1", help="default UDP push destination address")
    p.add_argument("--push-source-port", type=int, default=0,
                   help="UDP port the push is sent from (0 = any free port; see push_src= in the READY line)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scene", default="realman_table")
    p.add_argument("--state-format", choices=("arm_err", "err_list"), default="err_list",
                   help="current_arm_state error fields: the 3rd-generation firmware's err list (what the vendor's "
                        "SDK reads), or the older firmware's arm_err/sys_err ints")
    p.add_argument("--realtime", action="store_true", help="spin-wait the last ms of each physics step")
    p.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT")
    p.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT")
    p.add_argument("--camera-key", default="cogact/sim/realman/camera")
    p.add_argument("--state-key", default="cogact/sim/realman/state")
    p.add_argument("--camera-size", type=_size, default=(640, 480), help="rendered frame size, e.g. 224x224")
    p.add_argument("--camera-hz", type=float, default=10.0)
    p.add_argument("--state-hz", type=float, default=30.0)
    p.add_argument("--no-camera", action="store_true", help="publish sim state but no frames")
    p.add_argument("--task", default=None, help="instruction whose success is published with the sim state")
    p.add_argument("--can-gripper-interface", default=None, metavar="INTERFACE",
                   help="a PiPER CAN gripper on the fingers instead of the tool-port gripper, on this python-can "
                        "interface (udp_multicast: reachable from other processes)")
    p.add_argument("--can-gripper-channel", default=None, metavar="CHANNEL")
    p.add_argument("--can-gripper-port", type=int, default=None, metavar="PORT", help="udp_multicast: the UDP port")
    p.add_argument("--charuco-board", type=_board, default=None, metavar="JSON",
                   help="mount this ChArUco board rigidly on the hand, facing the camera at home, for cogact-calibrate "
                        "(calibration/board.py's BoardSpec.to_dict as JSON, e.g. "
                        '\'{"cols": 7, "rows": 5, "square_m": 0.035, "marker_m": 0.026, "dictionary": "DICT_5X5_100"}\')')
    p.add_argument("--drop-after", type=int, default=None, help="fault: close a client after N commands")
    p.add_argument("--inject-error", type=_code, default=0, help="fault: latch this system error code (0x100D)")
    p.add_argument("--inject-after", type=int, default=0, help="... after this many commands")
    p.add_argument("--no-reply", action="append", default=[], metavar="COMMAND",
                   help="fault: never answer this command")
    p.add_argument("--malformed-replies", type=int, default=0, help="fault: send the next N replies broken")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        listen = bind_tcp(args.host, args.port)
    except (PortInUse, OSError) as e:
        print(f"mock Realman controller: {e}", file=sys.stderr, flush=True)
        return 2
    if args.charuco_board is not None:  # the scene of sim_mocks/charuco_in_scene.py: the board on the hand
        from sim_mocks.charuco_in_scene import charuco_world  # cv2: only with --charuco-board

        world = charuco_world(args.scene, args.charuco_board, args.seed)
    else:
        from sim_mocks.world import SimWorld  # MuJoCo: loaded once the arguments are read

        world = SimWorld(args.scene, args.seed)
    faults = Faults(drop_after=args.drop_after, no_reply={c: -1 for c in args.no_reply},
                    malformed=args.malformed_replies)
    can_gripper = None
    if args.can_gripper_interface:
        from sim_mocks.piper_gripper_sim import PiperGripperOnWorld  # python-can: only with a CAN gripper

        bus_args = {"interface": args.can_gripper_interface, "channel": args.can_gripper_channel}
        if args.can_gripper_port is not None:
            bus_args["port"] = args.can_gripper_port
        try:
            can_gripper = PiperGripperOnWorld(world, bus_args)
        except Exception as e:  # noqa: BLE001 - python-can's reasons vary by interface
            print(f"mock Realman controller: cannot open the CAN gripper bus {bus_args}: {e}", file=sys.stderr, flush=True)
            world.close()
            return 2
    model = ControllerModel(world, state_format=args.state_format, push_ip=args.udp_ip, push_port=args.udp_port,
                            tool_gripper=can_gripper is None, attached=[can_gripper] if can_gripper else [])
    try:
        server = MockRealmanServer(world, model, faults, listen, args.host, realtime=args.realtime,
                                   inject_after=args.inject_after if args.inject_error else None,
                                   inject_code=args.inject_error, push_source_port=args.push_source_port)
    except PortInUse as e:
        print(f"mock Realman controller: {e}", file=sys.stderr, flush=True)
        listen.close()
        world.close()
        return 2
    pubs = None
    if args.zenoh_listen or args.zenoh_connect:
        pubs = ScenePublishers(world, args.zenoh_listen, args.zenoh_connect, args.camera_key, args.state_key,
                               None if args.no_camera else args.camera_size, args.camera_hz, args.state_hz, args.task)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    server.start()
    if can_gripper is not None:
        can_gripper.start()
    if pubs is not None:
        pubs.start()
    print(f"READY tcp={server.port} udp={args.udp_port} push_src={server.push_source_port}", flush=True)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        if pubs is not None:
            pubs.close()
        server.stop()
        if can_gripper is not None:
            can_gripper.close()
        world.close()
    return 0
