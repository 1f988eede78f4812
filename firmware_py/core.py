"""The NXTway-GS balancer step (facts section 1) in integer fixed point, as it would be written in C.

State words are int32 except the two long accumulators theta_ref and e,
which are int64 (Q32). Products are formed in int64 and brought back with
`(p + (1 << (s - 1))) >> s`: round half up (arithmetic shift = floor).
Every stored or intermediate value that could leave its declared range is
checked inline and saturated through the RangeTracker, never wrapped.
"""

from __future__ import annotations

from firmware_py.gains import FixedGains
from firmware_py.ranges import I64_MAX, I64_MIN, RangeTracker

PWM_MAX_Q16 = 100 << 16
ACC_LIMIT = 1 << 55  # voltage demand accumulator (Q32 V) limit, so that x100 stays within int64


def vmax_q16_of(battery_mv: int, g: FixedGains) -> int:
    """The motor voltage at 100 % PWM, BATTERY_GAIN x mV - BATTERY_OFFSET, in Q16 V (battery clamped to floor..ceiling)."""
    if battery_mv < g.battery_floor_mv:
        battery_mv = g.battery_floor_mv
    elif battery_mv > g.battery_ceiling_mv:
        battery_mv = g.battery_ceiling_mv
    return ((battery_mv * g.battery_gain_q30 + (1 << 13)) >> 14) - g.battery_offset_q16


class BalanceCore:
    """The balancer's state and its one-step update, all integers (see docs/firmware.md for the Q formats)."""

    __slots__ = (
        "g", "psi_q24", "psi_dot_q16", "theta_q16", "theta_lpf_q16", "theta_dot_q16",
        "r_dot_q28", "theta_ref_q32", "e_q32", "u_q16", "psi_slot", "_slots",
    )

    def __init__(self, gains: FixedGains, tracker: RangeTracker) -> None:
        self.g = gains
        add = tracker.add
        rate = add("gyro_rate_q20", "count", 20)
        self.psi_slot = psi = add("psi_q24", "rad", 24)
        psi_dot = add("psi_dot_q16", "rad/s", 16)
        theta = add("theta_q16", "rad", 16)
        lpf = add("theta_lpf_q16", "rad", 16)
        theta_dot = add("theta_dot_q16", "rad/s", 16)
        r_dot = add("r_dot_q28", "rad/s", 28)
        theta_ref = add("theta_ref_q32", "rad", 32, I64_MIN, I64_MAX)
        theta_err = add("theta_err_q16", "rad", 16)
        e = add("e_q32", "rad*s", 32, I64_MIN, I64_MAX)
        e16 = add("e_q16", "rad*s", 16)
        acc = add("v_demand_q32", "V", 32, -ACC_LIMIT, ACC_LIMIT)
        u = add("u_q16", "%", 16)
        # in the order step() unpacks them
        self._slots = (r_dot, theta, theta_dot, lpf, rate, psi_dot, theta_err, e16, acc, u, e, theta_ref, psi)
        self.reset()

    def reset(self) -> None:
        """All state to zero, as balance_init() does."""
        self.psi_q24 = 0
        self.psi_dot_q16 = 0
        self.theta_q16 = 0
        self.theta_lpf_q16 = 0
        self.theta_dot_q16 = 0
        self.r_dot_q28 = 0
        self.theta_ref_q32 = 0
        self.e_q32 = 0
        self.u_q16 = 0

    def step(self, cmd_forward: int, cmd_turn: int, gyro: int, offset_q20: int, motor_l_deg: int, motor_r_deg: int, vmax_q16: int) -> tuple[int, int]:
        """One 4 ms balance_control step: raw gyro count, Q20 offset, unwrapped motor degrees, Q16 Vmax -> (pwm_l, pwm_r)."""
        g = self.g
        r_dot_s, theta_s, theta_dot_s, lpf_s, rate_s, psi_dot_s, terr_s, e16_s, acc_s, u_s, e_s, tref_s, psi_s = self._slots

        # r_dot[k] = r_dot[k-1] + (1 - A_R) (cmd/100 K_THETADOT - r_dot[k-1])          (Q28 rad/s)
        r = self.r_dot_q28
        r += ((cmd_forward * g.rdot_per_cmd_q28 - r) * g.one_minus_ar_q30 + (1 << 29)) >> 30
        if not r_dot_s.mn <= r <= r_dot_s.mx:
            r = r_dot_s.track(r)

        # theta[k] = DEG2RAD (l + r) / 2 + psi[k-1]                                     (Q16 rad)
        psi = self.psi_q24
        psi16 = (psi + (1 << 7)) >> 8
        th = (((motor_l_deg + motor_r_deg) * g.deg2rad_q30 + (1 << 14)) >> 15) + psi16
        if not theta_s.mn <= th <= theta_s.mx:
            th = theta_s.track(th)

        # theta_dot = (lpf[k] - lpf[k-1]) / dt = (1 - A_D) / dt (theta[k] - lpf[k-1])     (Q16 rad/s)
        lpf = self.theta_lpf_q16
        d = th - lpf
        thd = (d * g.thetadot_gain_q20 + (1 << 19)) >> 20
        if not theta_dot_s.mn <= thd <= theta_dot_s.mx:
            thd = theta_dot_s.track(thd)
        lpf += (d * g.one_minus_ad_q30 + (1 << 29)) >> 30
        if not lpf_s.mn <= lpf <= lpf_s.mx:
            lpf = lpf_s.track(lpf)

        # psi_dot[k] = DEG2RAD (gyro - offset)                                          (Q16 rad/s)
        rate = (gyro << 20) - offset_q20
        if not rate_s.mn <= rate <= rate_s.mx:
            rate = rate_s.track(rate)
        psid = (rate * g.deg2rad_q30 + (1 << 33)) >> 34
        if not psi_dot_s.mn <= psid <= psi_dot_s.mx:
            psid = psi_dot_s.track(psid)

        # theta_ref[k-1] - theta[k] and e[k-1] in Q16 for the feedback
        tref = self.theta_ref_q32
        terr = ((tref + (1 << 15)) >> 16) - th
        if not terr_s.mn <= terr <= terr_s.mx:
            terr = terr_s.track(terr)
        e = self.e_q32
        e16 = (e + (1 << 15)) >> 16
        if not e16_s.mn <= e16 <= e16_s.mx:
            e16 = e16_s.track(e16)

        # voltage demand: K_I e + K_F (ref - x)                                          (Q32 V)
        acc = (
            g.ki_q16 * e16
            + g.kf0_q16 * terr
            - g.kf1_q16 * psi16
            + g.kf2_q16 * (((r + (1 << 11)) >> 12) - thd)
            - g.kf3_q16 * psid
        )
        if not acc_s.mn <= acc <= acc_s.mx:
            acc = acc_s.track(acc)

        # u = demand / Vmax x 100: rounded to nearest, halves away from zero              (Q16 %)
        n = acc * 100
        half = vmax_q16 >> 1
        u = (n + half) // vmax_q16 if n >= 0 else -((half - n) // vmax_q16)
        if not u_s.mn <= u <= u_s.mx:
            u = u_s.track(u)

        turn = cmd_turn * g.turn_per_cmd_q16
        pl = u + turn
        pr = u - turn
        top = PWM_MAX_Q16
        if pl > top:
            pl = top
        elif pl < -top:
            pl = -top
        if pr > top:
            pr = top
        elif pr < -top:
            pr = -top
        pwm_l = pl >> 16 if pl >= 0 else -((-pl) >> 16)
        pwm_r = pr >> 16 if pr >= 0 else -((-pr) >> 16)

        # state updates: e[k] = e[k-1] + dt terr; theta_ref[k] = theta_ref[k-1] + dt r_dot[k]; psi[k] = psi[k-1] + dt psi_dot[k]
        e += (terr * g.dt_q36 + (1 << 19)) >> 20
        if not e_s.mn <= e <= e_s.mx:
            e = e_s.track(e)
        tref += (r * g.dt_q34 + (1 << 29)) >> 30
        if not tref_s.mn <= tref <= tref_s.mx:
            tref = tref_s.track(tref)
        psi += (rate * g.psi_per_count_tick_q36 + (1 << 31)) >> 32
        if not psi_s.mn <= psi <= psi_s.mx:
            psi = psi_s.track(psi)

        self.r_dot_q28 = r
        self.theta_q16 = th
        self.theta_lpf_q16 = lpf
        self.theta_dot_q16 = thd
        self.psi_dot_q16 = psid
        self.e_q32 = e
        self.theta_ref_q32 = tref
        self.psi_q24 = psi
        self.u_q16 = u
        return pwm_l, pwm_r
