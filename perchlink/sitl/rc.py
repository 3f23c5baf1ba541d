"""RC overrides: RC_CHANNELS_OVERRIDE and MANUAL_CONTROL, their release and the RC_TIMEOUT failsafe.

An override takes an actuator from whoever commanded it (a command or a scenario being played); on
release or failsafe the actuator goes back to that command. Semantics in docs/sitl.md.
"""

from __future__ import annotations

from .telemetry import N_SERVOS, PWM_MAX, PWM_MIN, mavlink

INT16_MAX = 32767



class RcMixin:
    """RC overrides, for :class:`~perchlink.sitl.adapter.MavlinkAdapter`: keeps the commands from
    before an override in ``_rc_saved`` and the time of the last override in ``_rc_last``."""

    def _rc_override(self, link, addr, msg) -> None:
        out = {}
        release = []
        for ch in range(1, 19):
            v = getattr(msg, f"chan{ch}_raw")
            name = self.servo_map.get(ch) if ch <= N_SERVOS else None
            if v == 65535 or (ch > 8 and v == 0) or name is None:
                continue
            if v == 0 or (ch > 8 and v == 65534):
                release.append(name)
                continue
            if PWM_MIN <= v <= PWM_MAX:
                out[name] = self.pwm_to_si(name, v)
        self._rc_apply(out, "RC_CHANNELS_OVERRIDE")
        self._rc_release(release)
        self._rc_last = self.core.t

    def _rc_apply(self, out: dict[str, float], source: str) -> None:
        """Override commands (RC_CHANNELS_OVERRIDE, MANUAL_CONTROL): the command from before is kept
        for the release or the failsafe; a scenario's schedule is suspended meanwhile."""
        if out and self.player is not None:
            self.player.suspend(out, source)
        for name in out:
            if name not in self._rc_saved:
                self._rc_saved[name] = float(self.core.cmd[self.core.index[name]])
        for name, v in out.items():
            self.core.set_command(name, v)
        if out:
            self._record_command(out, "mavlink:" + source)
            self._note_mode()

    def _manual_control(self, link, addr, msg) -> None:
        """MANUAL_CONTROL: x (pitch stick, -1000..1000, + forward) -> delta_e normalized over
        [DELTA_E_MIN, DELTA_E_MAX] (+1000 = MAX, trailing edge down: nose down); z (0..1000) -> throttle
        over [THROTTLE_MIN, THROTTLE_MAX]; INT16_MAX = axis unused; values beyond the range are clamped.
        Same override semantics and RC_TIMEOUT failsafe as RC_CHANNELS_OVERRIDE."""
        self.counters.inc("manual_control")
        out = {}
        if msg.x != INT16_MAX:
            out["delta_e"] = self.normalized_to_si("delta_e", min(max(msg.x, -1000), 1000) / 1000.0)
        if msg.z != INT16_MAX:
            out["throttle"] = self.normalized_to_si("throttle", min(max(msg.z, 0), 1000) / 500.0 - 1.0)
        self._rc_apply(out, "MANUAL_CONTROL")
        if out:
            self._rc_last = self.core.t

    def _rc_release(self, names) -> None:
        names = [n for n in names if n in self._rc_saved]
        if self.player is not None:
            for n in self.player.resume(names):  # back on the scenario's schedule
                self._rc_saved.pop(n, None)
        back = {n: self._rc_saved.pop(n) for n in names if n in self._rc_saved}
        if back:
            for n, v in back.items():
                self.core.set_command(n, v)
        if names:
            self._record_command({n: float(self.core.cmd[self.core.index[n]]) for n in names}, "RC release")
            self._note_mode()

    def check_rc_timeout(self) -> None:
        """Failsafe: overrides end RC_TIMEOUT s (simulation time) after the last RC_CHANNELS_OVERRIDE."""
        if self._rc_saved and self._rc_last is not None and self.core.t - self._rc_last > self.rc_timeout:
            names = sorted(self._rc_saved)
            self._rc_release(names)
            self.counters.inc("rc_failsafes")
            self.statustext("RC override lost: back to commanded " + ", ".join(names), mavlink.MAV_SEVERITY_WARNING)
            self.event("failsafe", "RC override timeout: " + ", ".join(names))


__all__ = ["RcMixin", "INT16_MAX"]
