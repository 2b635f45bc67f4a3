"""The firmware's emulator image running in QEMU, its link UART on a loopback TCP port.

QEMU's ``netduinoplus2`` machine (STM32F405, the same Cortex-M4F core and memory layout as the
STM32F4 Discovery's STM32F407) runs the emulator build of the firmware; the link UART (USART1,
QEMU's first ``-serial``) is a TCP server on ``127.0.0.1:PORT`` that pyserial opens as
``socket://127.0.0.1:PORT``. Semihosting output of the firmware (its console) goes to a log file.

>>> with Emulator(port=0) as emu:          # doctest: +SKIP
...     link = SerialLink(emu.url)

The image is built by ``make firmware`` (or ``bash scripts/firmware.sh build --board
emulator``); its path is found by :func:`default_image` unless given. A wheel built by
``make wheel`` carries the emulator image and the Discovery images (ELF and BIN) as package
data (``omniadrc/images/``); :func:`firmware_image` finds any of them, and
``omniadrc firmware-path`` prints where the image to flash is.

**No QEMU outlives its starter.** QEMU runs in its own session (a Ctrl-C at the terminal
reaches only the host program, which then stops QEMU itself) and with the parent-death signal
``SIGTERM`` (``prctl(PR_SET_PDEATHSIG)``, set by ``setpriv --pdeathsig`` before QEMU is
executed): when the process that started it ends in any way, a crash or ``SIGKILL`` included,
the kernel stops QEMU. The ``omniadrc`` command line turns ``SIGTERM`` and ``SIGHUP`` into the
same orderly unwinding as Ctrl-C (see :func:`signals_as_interrupt`), so a session disarms the
board and :meth:`Emulator.stop` runs before the program exits. The parent-death signal
follows the *thread* that started QEMU: start it from a thread that lives as long as it.
"""

from __future__ import annotations

import contextlib
import functools
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from types import FrameType, TracebackType

from omniadrc.link.errors import EmulatorError
from omniadrc.link.linkmodel import LinkBridge, LinkModel
from omniadrc.link.qemu import ICOUNT, qemu_command

#: Environment variable that overrides the image path.
IMAGE_ENV = "OMNIADRC_EMULATOR_IMAGE"

#: Where ``scripts/firmware.sh build --board emulator`` leaves the image, relative to the
#: repository root.
IMAGE_CANDIDATES: tuple[str, ...] = ("firmware/out/emulator/omniadrc.elf",)

#: The boards whose images a wheel carries, and the images of each (``make wheel``).
PACKAGED_IMAGES: dict[str, tuple[str, ...]] = {
    "emulator": ("omniadrc.elf",),
    "discovery": ("omniadrc.elf", "omniadrc.bin", "link_echo.elf", "link_echo.bin"),
}

#: The package-data folder of the images in an installed wheel: ``<board>/<name>``.
PACKAGED_IMAGE_DIR = Path(__file__).resolve().parents[1] / "images"

#: ``-icount`` argument giving one virtual nanosecond per instruction (so the firmware's
#: SysTick counts instructions; see ``firmware/README.md``, "The emulator").
ICOUNT_INSTRUCTIONS = ICOUNT["instructions"]

BUILD_HINT = "build it with `make firmware` (or `bash scripts/firmware.sh build --board emulator`)"


def repository_root() -> Path | None:
    """The source checkout this package runs from (the folder holding ``firmware/``), if any.

    Looks upwards from this file (an editable install) and from the current directory.
    """
    starts = [Path(__file__).resolve().parent, Path.cwd().resolve()]
    for start in starts:
        for folder in (start, *start.parents):
            if (folder / "firmware" / "Cargo.toml").is_file():
                return folder
    return None


def default_image() -> Path:
    """Path of the emulator image: ``$OMNIADRC_EMULATOR_IMAGE``, else the image packaged in
    the wheel, else the build output of the source checkout.

    Raises :class:`EmulatorError` (saying how to build it) when there is none.
    """
    env = os.environ.get(IMAGE_ENV)
    if env:
        path = Path(env)
        if not path.is_file():
            raise EmulatorError(f"{IMAGE_ENV}={env}: no such file; {BUILD_HINT}")
        return path
    return firmware_image("emulator", "elf")


def firmware_image(board: str = "discovery", fmt: str = "elf", name: str = "omniadrc") -> Path:
    """Path of a firmware image: ``<board>/<name>.<fmt>`` (``board`` ``discovery`` or
    ``emulator``, ``fmt`` ``elf`` or ``bin``), from the wheel's package data, else from the
    build output of the source checkout (``firmware/out/``).

    Raises ``ValueError`` for an unknown board, format or name, and :class:`EmulatorError`
    (saying how to build it) when the image is in neither place.
    """
    if board not in PACKAGED_IMAGES:
        raise ValueError(f"board must be one of {', '.join(PACKAGED_IMAGES)}, got {board!r}")
    if fmt not in ("elf", "bin"):
        raise ValueError(f"format must be elf or bin, got {fmt!r}")
    if name not in ("omniadrc", "link_echo"):
        raise ValueError(f"image must be omniadrc or link_echo, got {name!r}")
    file = f"{name}.{fmt}"
    packaged = PACKAGED_IMAGE_DIR / board / file
    if packaged.is_file():
        return packaged
    root = repository_root()
    if root is not None:
        path = root / "firmware" / "out" / board / file
        if path.is_file():
            return path
    where = f" under {root}" if root is not None else ""
    what = "emulator image" if board == "emulator" else f"{board} image {file}"
    hint = BUILD_HINT if board == "emulator" else "build it with `make firmware`"
    raise EmulatorError(f"the firmware {what} was not found{where}; {hint}")


def _native_key_kind(key: bytes) -> str:
    from omniadrc import _native

    return str(_native.link_key_kind(key))


def find_qemu() -> str:
    """Path of ``qemu-system-arm``; :class:`EmulatorError` naming the package if missing."""
    path = shutil.which("qemu-system-arm")
    if path is None:
        raise EmulatorError(
            "qemu-system-arm was not found on PATH; install it "
            "(Debian/Ubuntu: apt-get install qemu-system-arm)"
        )
    return path


@functools.cache
def die_with_parent() -> tuple[str, ...]:
    """The command prefix that makes the program it executes receive ``SIGTERM`` when its
    parent ends (``setpriv --pdeathsig TERM --``, util-linux); empty when ``setpriv`` is
    missing or too old, in which case only the signal handlers protect against orphans."""
    path = shutil.which("setpriv")
    if path is None:
        return ()
    try:
        text = subprocess.run(
            [path, "--help"], capture_output=True, text=True, timeout=5, check=False
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return ()
    return (path, "--pdeathsig", "TERM", "--") if "--pdeathsig" in text else ()


class Terminated(KeyboardInterrupt):
    """``SIGTERM`` or ``SIGHUP`` received: unwinds like Ctrl-C (``finally`` blocks, context
    managers, a session's disarm) and ends the program with status ``128 + signum``."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


@contextlib.contextmanager
def signals_as_interrupt(
    signums: tuple[int, ...] = (signal.SIGTERM, signal.SIGHUP),
) -> Iterator[None]:
    """Within the block, ``signums`` raise :class:`Terminated` in the main thread (the
    previous handlers come back afterwards). Outside the main thread it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        raise Terminated(signum)

    previous = {s: signal.signal(s, handler) for s in signums}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Emulator:
    """Context manager that boots the emulator image in QEMU and stops it on exit.

    Parameters
    ----------
    port:
        TCP port of the link UART on 127.0.0.1; 0 picks a free one.
    image:
        Emulator ELF; :func:`default_image` when ``None``.
    icount:
        ``-icount`` argument (``None``: QEMU's default, virtual time follows the wall clock).
    console_log:
        File receiving the firmware's semihosting console and QEMU's messages; a temporary
        file when ``None`` (its path is :attr:`console_log`).
    start_timeout:
        Seconds to wait for the TCP port to accept.
    key:
        The board's link key: ``"new"`` (the default) draws a fresh one for this emulator
        (:attr:`key` holds it, to give the host: ``SerialLink(emu.url, key=emu.key)``);
        ``bytes`` or a key file's path: that key (or the insecure marker); ``None``: no key,
        the board refuses to arm (``omniadrc emulate`` without ``--key``). The key is loaded
        into the emulated key sector (``qemu.qemu_command``).
    link_model:
        How slow the link is (:class:`omniadrc.link.linkmodel.LinkModel`): ``None`` or
        ``ideal`` connects the host to QEMU's port directly; ``uart`` and ``bluetooth`` put a
        :class:`~omniadrc.link.linkmodel.LinkBridge` on ``port`` in front of QEMU, which then
        listens on a free port of its own (:attr:`qemu_port`).
    """

    def __init__(
        self,
        port: int = 0,
        image: str | Path | None = None,
        icount: str | None = None,
        console_log: str | Path | None = None,
        start_timeout: float = 10.0,
        link_model: LinkModel | None = None,
        key: bytes | str | Path | None = "new",
    ) -> None:
        from omniadrc.link import keys

        if isinstance(key, str) and key == "new":
            key = keys._new_key()
        elif isinstance(key, (str, Path)):
            key = keys.load_board_key(key)
        elif key is not None and _native_key_kind(key) == "missing":
            raise ValueError("the emulator's key is not a link key (all 0xFF or all zero)")
        #: The board's key-sector content (None: no key), what the host signs with unless it
        #: is the insecure marker (then the host needs no key: :attr:`host_key`).
        self.board_key: bytes | None = key
        self._key_dir: tempfile.TemporaryDirectory[str] | None = None
        self._key_file: str | None = None
        self.qemu = find_qemu()
        self.image = Path(image) if image is not None else default_image()
        if not self.image.is_file():
            raise EmulatorError(f"emulator image {self.image}: no such file; {BUILD_HINT}")
        if port < 0 or port > 65535:
            raise ValueError(f"port must be in 0..65535, got {port}")
        self.requested_port = port
        self.port = port
        self.icount = icount
        self.start_timeout = start_timeout
        self._own_log = console_log is None
        if console_log is None:
            fd, name = tempfile.mkstemp(prefix="omniadrc-qemu-", suffix=".log")
            os.close(fd)
            console_log = name
        self.console_log = Path(console_log)
        self.process: subprocess.Popen[bytes] | None = None
        self.link_model = link_model if link_model is not None and link_model.bridged else None
        self.bridge: LinkBridge | None = None
        #: QEMU's own serial port (the same as :attr:`port` without a bridge).
        self.qemu_port = port

    @property
    def key(self) -> bytes | None:
        """The key the host needs for this board (None: a board without a key, or started
        insecure: the host signs with the public all-zero key)."""
        if self.board_key is None or _native_key_kind(self.board_key) != "key":
            return None
        return self.board_key

    @property
    def key_path(self) -> str | None:
        """A key file (mode 0600, removed with the emulator) of :attr:`key` while the emulator
        runs, for a host started as a command (``--key``); None when the host needs none."""
        return self._key_file if self.key is not None else None

    def _write_key_file(self) -> None:
        if self.board_key is None or self._key_file is not None:
            return
        self._key_dir = tempfile.TemporaryDirectory(prefix="omniadrc-key-")
        path = Path(self._key_dir.name) / "link.key"
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        try:
            os.write(fd, self.board_key)
        finally:
            os.close(fd)
        self._key_file = str(path)

    @property
    def url(self) -> str:
        """The pyserial URL of the link (``socket://127.0.0.1:PORT``; the bridge's with a link
        model, else QEMU's UART)."""
        return f"socket://127.0.0.1:{self.port}"

    @property
    def command(self) -> list[str]:
        """The QEMU command line (with the port in use)."""
        return qemu_command(
            str(self.image), self.qemu_port, self.icount, self.qemu, self._key_file
        )

    def bridge_summary(self) -> str:
        """What the bridge carried, for the console (empty without a bridge)."""
        if self.bridge is None:
            return ""
        st = self.bridge.stats
        return (
            f" (link bridge: {st.connections} connection(s), {st.tx_frames} frames from the "
            f"board, {st.tx_dropped} dropped by its transmit ring)"
        )

    def describe_key(self) -> str:
        """The board's key state in one line."""
        if self.board_key is None:
            return "none: the board refuses to arm (give one: --key FILE, see omniadrc keygen)"
        if self.key is None:
            return "insecure on purpose: anyone on the link can arm the board"
        return "loaded (the host needs the same file: --key FILE)"

    def describe_link(self) -> str:
        """The link model in one line."""
        return (self.link_model or LinkModel("ideal")).describe()

    @property
    def pid(self) -> int | None:
        """QEMU's process id while it runs (``setpriv`` executes QEMU in its own process)."""
        return self.process.pid if self.process is not None else None

    def start(self) -> Emulator:
        """Starts QEMU and waits until the link port accepts connections."""
        if self.process is not None:
            raise RuntimeError("emulator already started")
        self._write_key_file()
        bridged = self.link_model is not None
        attempts = 3 if self.requested_port == 0 or bridged else 1
        last_error = ""
        for _ in range(attempts):
            self.qemu_port = free_port() if bridged else self.requested_port or free_port()
            self.port = self.qemu_port
            with open(self.console_log, "wb") as log:
                self.process = subprocess.Popen(
                    [*die_with_parent(), *self.command],
                    stdin=subprocess.DEVNULL,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    start_new_session=True,
                )
            ok, last_error = self._wait_ready()
            if ok:
                if self.link_model is not None:
                    try:
                        self.bridge = LinkBridge(
                            self.link_model, self.qemu_port, self.requested_port
                        ).start()
                    except OSError as exc:
                        self.stop()
                        raise EmulatorError(
                            f"the link bridge cannot listen on port {self.requested_port}: {exc}"
                        ) from None
                    self.port = self.bridge.port
                return self
            self.stop()
        raise EmulatorError(f"QEMU did not start: {last_error}")

    def _wait_ready(self) -> tuple[bool, str]:
        assert self.process is not None
        deadline = time.monotonic() + self.start_timeout
        while time.monotonic() < deadline:
            code = self.process.poll()
            if code is not None:
                return False, f"exit status {code}: {self.console_text().strip()[-500:]}"
            try:
                with socket.create_connection(("127.0.0.1", self.qemu_port), timeout=0.2):
                    return True, ""
            except OSError:
                time.sleep(0.05)
        return False, f"port {self.qemu_port} did not accept within {self.start_timeout} s"

    def running(self) -> bool:
        """True while QEMU runs."""
        return self.process is not None and self.process.poll() is None

    def console_text(self) -> str:
        """What the firmware printed on its semihosting console so far."""
        try:
            return self.console_log.read_text(errors="replace")
        except OSError:
            return ""

    def stop(self) -> None:
        """Stops the bridge and QEMU (SIGTERM, then SIGKILL after 2 s); idempotent."""
        if self.bridge is not None:
            self.bridge.stop()
            self.bridge = None
        proc = self.process
        self.process = None
        if proc is None:
            return
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=2.0)

    def close(self) -> None:
        """Stops QEMU and removes the temporary console log."""
        self.stop()
        if self._own_log:
            self.console_log.unlink(missing_ok=True)
        if self._key_dir is not None:
            self._key_dir.cleanup()
            self._key_dir = None
            self._key_file = None

    def __enter__(self) -> Emulator:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def run_until_interrupted(emulator: Emulator) -> int:
    """Runs ``emulator`` until Ctrl-C (returns 0), ``SIGTERM`` or ``SIGHUP`` (:class:`Terminated`
    propagates once QEMU is stopped); prints the URL to connect to and QEMU's pid.

    Raises :class:`EmulatorError` with the end of the firmware's console if QEMU exits on its
    own (a firmware fault).
    """
    with emulator:
        try:
            # Inside the try: a Ctrl-C as soon as the first line is out stops cleanly too.
            print(
                f"emulator running: {emulator.url}  (image {emulator.image}, qemu pid "
                f"{emulator.pid})",
                flush=True,
            )
            print(f"link: {emulator.describe_link()}", flush=True)
            print(f"link key: {emulator.describe_key()}", flush=True)
            print(f"firmware console: {emulator.console_log}", flush=True)
            print("press Ctrl-C to stop", flush=True)
            while emulator.running():
                time.sleep(0.2)
        except Terminated:
            print(f"stopping the emulator{emulator.bridge_summary()}", flush=True)
            raise
        except KeyboardInterrupt:
            print(f"stopping the emulator{emulator.bridge_summary()}", flush=True)
            return 0
        text = emulator.console_text().strip()
        raise EmulatorError(f"QEMU exited on its own; console: {text[-500:] or '(empty)'}")
