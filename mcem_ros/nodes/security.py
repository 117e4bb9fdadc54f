"""DDS Security (SROS2) switched on by ``ROS_SECURITY_ENABLE=true``: one clear line, never a
traceback, when it cannot work.

Two things can stand in the way (docs/security.md):

- the middleware has no DDS Security plugins, as the Fast DDS of the PyPI wheels. Asked for a
  secured participant it answers "This Fast DDS version doesn't have the security libraries"
  when a keystore is given, and without one rcl's default strategy (Permissive) would run the
  node unsecured without a word. :func:`check_security` therefore asks the middleware first: it
  creates a node in a throwaway context whose security files are placeholders, which a
  middleware without the plugins refuses with that answer (one with them fails on the
  placeholders, and the node starts as ROS 2 decides);
- the keystore or the node's enclave is missing or broken (rcl refuses to start):
  :func:`security_error` turns rcl's error into one line.
"""
from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping
from pathlib import Path

#: what Fast DDS built without the security plugins says when a secured participant is asked for
NO_PLUGINS = "doesn't have the security libraries"
#: the files rcl and rmw look for in an enclave folder
ENCLAVE_FILES = ("identity_ca.cert.pem", "cert.pem", "key.pem", "permissions_ca.cert.pem",
                 "governance.p7s", "permissions.p7s")
SEE = "see docs/security.md"


class SecurityError(ValueError):
    """ROS_SECURITY_ENABLE=true cannot be honoured; the message is one line: what is missing and
    what to do."""


def security_enabled(environ: Mapping[str, str] = os.environ) -> bool:
    """rcl's test of ROS_SECURITY_ENABLE (the exact, case-sensitive value 'true')."""
    return environ.get("ROS_SECURITY_ENABLE", "") == "true"


def _rmw() -> str:
    return os.environ.get("RMW_IMPLEMENTATION", "") or "rmw_fastrtps_cpp"


def no_plugins_message() -> str:
    return (f"ROS_SECURITY_ENABLE=true, but the middleware ({_rmw()}) has no DDS Security: its "
            f"Fast DDS is built without the security plugins (as the PyPI wheels are); unset "
            f"ROS_SECURITY_ENABLE and keep the ROS domain on an isolated network, or run on a ROS 2 "
            f"install whose Fast DDS has them (-DSECURITY=ON) with SROS2 keys; {SEE}")


def _probe_refuses() -> bool:
    """True when the middleware refuses a secured participant for want of the plugins."""
    import rclpy  # rclpy: only in a node (mcem security runs without it)
    from rclpy.context import Context  # rclpy: only in a node (mcem security runs without it)
    from rclpy.logging import LoggingSeverity, set_logger_level  # rclpy: only in a node (mcem security runs without it)

    keys: dict[str, str | None] = {k: os.environ.get(k) for k in (
        "ROS_SECURITY_KEYSTORE", "ROS_SECURITY_STRATEGY", "ROS_SECURITY_ENCLAVE_OVERRIDE")}
    with tempfile.TemporaryDirectory(prefix="mcem_security_probe_") as ks:
        enclave = Path(ks) / "enclaves" / "probe"
        enclave.mkdir(parents=True)
        for name in ENCLAVE_FILES:
            (enclave / name).write_text("placeholder\n")
        os.environ.update(ROS_SECURITY_KEYSTORE=ks, ROS_SECURITY_STRATEGY="Enforce",
                          ROS_SECURITY_ENCLAVE_OVERRIDE="/probe")
        ctx = Context()
        set_logger_level("rcl", LoggingSeverity.WARN)  # rcl's note on the placeholder keystore
        try:
            rclpy.init(context=ctx, args=[])
            node = rclpy.create_node("mcem_security_probe", context=ctx, enable_rosout=False,
                                     start_parameter_services=False)
            node.destroy_node()
            return False
        except Exception as exc:  # rclpy's RCLError, whatever the middleware says
            return NO_PLUGINS in str(exc)
        finally:
            ctx.try_shutdown()
            set_logger_level("rcl", LoggingSeverity.UNSET)
            for k, v in keys.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v


def check_security_value(environ: Mapping[str, str] = os.environ) -> None:
    """SecurityError for a ROS_SECURITY_ENABLE that rcl does not take as 'true' but a person
    means as on ('TRUE', '1', 'yes', ...): rcl would run unsecured without a word."""
    value = environ.get("ROS_SECURITY_ENABLE")
    if value is None or value in ("true", "false", ""):
        return
    raise SecurityError(f"ROS_SECURITY_ENABLE={value!r}: rcl turns security on only for exactly 'true' "
                        f"(this value would run unsecured without a word); allowed: true, false, or "
                        f"unset; {SEE}")


def check_security() -> None:
    """SecurityError when ROS_SECURITY_ENABLE is not 'true', 'false' or unset, or is 'true' and
    the middleware has no DDS Security (probed only then, once per process, before the node or
    run starts ROS)."""
    check_security_value()
    if security_enabled() and _probe_refuses():
        raise SecurityError(no_plugins_message())


def security_error(exc: BaseException) -> SecurityError | None:
    """The one-line SecurityError for an rcl error of init or node creation while security is
    on (None when security is off: then it is no security matter)."""
    if not security_enabled():
        return None
    text = " ".join(str(exc).split())
    if NO_PLUGINS in text:
        return SecurityError(no_plugins_message())
    keystore = os.environ.get("ROS_SECURITY_KEYSTORE", "") or "(unset)"
    strategy = os.environ.get("ROS_SECURITY_STRATEGY", "") or "Permissive"
    return SecurityError(
        f"ROS_SECURITY_ENABLE=true: rcl refused to start ({text.split(', at ')[0]}) with "
        f"ROS_SECURITY_KEYSTORE={keystore}, ROS_SECURITY_STRATEGY={strategy}: create the keystore and "
        f"this node's enclave (ros2 security create_keystore / create_enclave, --ros-args --enclave "
        f"PATH), or unset ROS_SECURITY_ENABLE; {SEE}")
