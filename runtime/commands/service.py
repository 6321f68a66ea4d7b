"""`hexplore install-service`: the systemd units of systemd/ rendered with this machine's real paths.

    hexplore install-service --dry-run                        # print what would be written, write nothing
    sudo /opt/hexplore/venv/bin/hexplore install-service      # the venv running it, /etc/hexplore/robot.toml

Writes ``<prefix>/etc/systemd/system/hexplore.service`` (ExecStart = the venv's ``bin/hexplore run --config FILE``,
User/Group = ``--user``), ``hexplore-can.service`` (the ``ip`` found here), ``<prefix>/etc/sysusers.d/hexplore.conf``
(the user) and ``<prefix>/etc/sysctl.d/90-hexplore.conf`` (net.core.rmem_max for the config's lidar receive buffer).
It refuses, in one line, a venv without ``bin/hexplore``, a config that is missing or does not load, and a prefix it
cannot write. It never starts anything: the next steps (systemd-sysusers, daemon-reload, enable) are printed.
"""
from __future__ import annotations

import os
import re
import sys
from pathlib import Path

from ..cli import CliError

CHECKOUT_TEMPLATES = Path(__file__).resolve().parents[2] / "systemd"          # a checkout (editable install)
INSTALLED_TEMPLATES = Path(sys.prefix) / "share" / "hexplore" / "systemd"      # a wheel's data files


def templates_dir() -> Path:
    """systemd/ of the checkout this runs from, else the copy a plain install put under <venv>/share/hexplore."""
    # (a plain install's parents[2] is site-packages, where python-systemd's own `systemd` package may live)
    return CHECKOUT_TEMPLATES if (CHECKOUT_TEMPLATES / "hexplore.service").is_file() else INSTALLED_TEMPLATES
DEFAULT_EXEC = "/opt/hexplore/venv/bin/hexplore"
DEFAULT_CONFIG = "/etc/hexplore/robot.toml"
DEFAULT_USER = "hexplore"
DEFAULT_IP = "/sbin/ip"
IP_CANDIDATES = ("/sbin/ip", "/usr/sbin/ip", "/bin/ip", "/usr/bin/ip")   # iproute2, with or without a merged /usr
SAFE_PATH = re.compile(r"[A-Za-z0-9_./+@:,=-]+")   # nothing a unit file would quote, expand or split
USER_NAME = re.compile(r"[a-z_][a-z0-9_-]{0,30}")
HOME_DIRS = ("/home/", "/root/", "/run/user/")
# template in systemd/ -> where it goes under the prefix
FILES = {"hexplore.service": "etc/systemd/system/hexplore.service",
         "hexplore-can.service": "etc/systemd/system/hexplore-can.service",
         "hexplore.sysusers.conf": "etc/sysusers.d/hexplore.conf",
         "hexplore.sysctl.conf": "etc/sysctl.d/90-hexplore.conf"}


def register(commands) -> None:
    p = commands.top("install-service", "install the systemd units (hexplore.service, hexplore-can.service) with "
                                        "this machine's paths", _install)
    p.add_argument("--prefix", type=Path, default=Path("/"), metavar="DIR",
                   help="root to install under (default /: the real install; a staging root for an image)")
    p.add_argument("--dry-run", action="store_true", help="print the rendered files and what would be done")
    p.add_argument("--venv", type=Path, default=Path(sys.prefix), metavar="DIR",
                   help="the venv whose bin/hexplore the service runs (default: the one running this command)")
    p.add_argument("--config", type=Path, default=Path(DEFAULT_CONFIG), metavar="FILE",
                   help=f"the robot's config the service runs with (default {DEFAULT_CONFIG})")
    p.add_argument("--user", default=DEFAULT_USER, metavar="NAME", help="the service's user and group (default "
                                                                        f"{DEFAULT_USER})")


def render(templates: Path, exe: str, config: str, user: str, ip: str, rmem_max: int,
           protect_home: str = "yes") -> dict[str, str]:
    """File name under the prefix -> its rendered text."""
    out = {}
    for name, target in FILES.items():
        try:
            text = (templates / name).read_text(encoding="utf-8")
        except OSError as exc:
            raise CliError(f"unit template {templates / name} cannot be read ({exc.strerror or exc}): "
                           f"neither a checkout's systemd/ nor an install's share/hexplore/systemd has it") from None
        if name == "hexplore.service":
            text = _sub(text, f"ExecStart={DEFAULT_EXEC} run --config {DEFAULT_CONFIG}\n",
                        f"ExecStart={_unit_path(exe)} run --config {_unit_path(config)}\n")
            text = _sub(text, f"\nUser={DEFAULT_USER}\nGroup={DEFAULT_USER}\n", f"\nUser={user}\nGroup={user}\n")
            text = _sub(text, "\nProtectHome=yes\n", f"\nProtectHome={protect_home}\n")
        elif name == "hexplore-can.service":
            text = text.replace(f"{DEFAULT_IP} link", f"{_unit_path(ip)} link")
        elif name == "hexplore.sysusers.conf":
            text = _sub(text, f"\nu {DEFAULT_USER} ", f"\nu {user} ")
        else:
            text = re.sub(r"(?m)^net\.core\.rmem_max = \d+$", f"net.core.rmem_max = {rmem_max}", text)
        out[target] = text
    return out


def _sub(text: str, old: str, new: str) -> str:
    if text.count(old) != 1:
        raise CliError(f"unit template changed: {old.strip()!r} not found once")
    return text.replace(old, new)


def _unit_path(path: str) -> str:
    return path.replace("%", "%%")              # a unit's specifier character


def _checked_path(path: Path, what: str) -> str:
    text = str(path)
    if not SAFE_PATH.fullmatch(text):
        raise CliError(f"{what} {text!r}: a path with spaces, quotes, '$' or '\\' cannot go into a unit file")
    return text


def _find_ip() -> str:
    for candidate in IP_CANDIDATES:
        if os.access(candidate, os.X_OK):
            return candidate
    raise CliError(f"no `ip` (iproute2) found at {', '.join(IP_CANDIDATES)}: hexplore-can.service needs it")


def _writable_root(prefix: Path, dry_run: bool) -> None:
    """Refuse a prefix where the files cannot be written (dry run: judged from the nearest existing folder)."""
    probe = prefix
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise CliError(f"prefix {prefix}: {probe} is not a directory")
    if dry_run:
        if not os.access(probe, os.W_OK | os.X_OK):
            raise CliError(f"prefix {prefix} is not writable")
        return
    for target in FILES.values():
        folder = prefix / Path(target).parent
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise CliError(f"prefix {prefix} is not writable: {folder}: {exc.strerror or exc}") from None
        if not os.access(folder, os.W_OK | os.X_OK):
            raise CliError(f"prefix {prefix} is not writable: {folder}")


def _install(args) -> int:
    user = args.user
    if not USER_NAME.fullmatch(user):
        raise CliError(f"--user {user!r}: expected a system user name ([a-z_][a-z0-9_-]*, at most 31 characters)")
    venv = args.venv.absolute()
    exe = venv / "bin" / "hexplore"
    if not (exe.is_file() and os.access(exe, os.X_OK)):
        raise CliError(f"--venv {args.venv}: no executable bin/hexplore in it (pip install hexplore into it first)")
    config = args.config.absolute()
    if not config.is_file():
        raise CliError(f"--config {args.config}: no such file (the robot's config, e.g. configs/robot.toml "
                       f"copied to {DEFAULT_CONFIG})")
    exe_s, config_s = _checked_path(exe, "--venv"), _checked_path(config, "--config")
    from ..robot_run import FOREIGN_TABLES
    from ..settings import load_settings
    settings, _ = load_settings(config, foreign=FOREIGN_TABLES)     # a config that does not load: one line, exit 1
    ip = _find_ip()
    in_home = [p for p in (exe_s, config_s) if p.startswith(HOME_DIRS)]
    files = render(templates_dir(), exe_s, config_s, user, ip, max(settings.lidar.rcvbuf_bytes, 212_992),
                   "read-only" if in_home else "yes")
    prefix = args.prefix
    _writable_root(prefix, args.dry_run)
    real = prefix.absolute() == Path("/")
    for target, text in files.items():
        path = prefix / target
        if args.dry_run:
            print(f"# --- would write {path}\n{text}", end="" if text.endswith("\n") else "\n")
        else:
            _write(path, text)
            print(f"wrote {path}")
    if in_home:
        print(f"note: {', '.join(in_home)} under a home directory: ProtectHome=read-only, and user {user} must be "
              f"able to read it")
    steps = ["systemd-sysusers", "sysctl --system", "systemctl daemon-reload",
             "systemctl enable --now hexplore-can.service hexplore.service"]
    if real:
        print(("would then need: " if args.dry_run else "next: ") + "; ".join(steps))
    else:
        print(f"{'would stage' if args.dry_run else 'staged'} under {prefix}; on the target: " + "; ".join(steps))
    return 0


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except OSError as exc:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        raise CliError(f"cannot write {path}: {exc.strerror or exc}") from None
