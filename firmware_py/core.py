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

# RangeTracker indices of the core's variables (declared in this order by BalanceCore.__init__).
V_RATE, V_PSI, V_PSI_DOT, V_THETA, V_LPF, V_THETA_DOT, V_RDOT, V_TREF, V_TERR, V_E, V_E16, V_ACC, V_U = range(13)


def declare_core_variables(tr: RangeTracker) -> None:
    """Declare the core's variables in the V_* order."""
    tr.add("gyro_rate_q20", "count", 20)
    tr.add("psi_q24", "rad", 24)
    tr.add("psi_dot_q16", "rad/s", 16)
    tr.add("theta_q16", "rad", 16)
    tr.add("theta_lpf_q16", "rad", 16)
    tr.add("theta_dot_q16", "rad/s", 16)
    tr.add("r_dot_q28", "rad/s", 28)
    tr.add("theta_ref_q32", "rad", 32, I64_MIN, I64_MAX)
    tr.add("theta_err_q16", "rad", 16)
    tr.add("e_q32", "rad*s", 32, I64_MIN, I64_MAX)
    tr.add("e_q16", "rad*s", 16)
    tr.add("v_demand_q32", "V", 32, -ACC_LIMIT, ACC_LIMIT)
    tr.add("u_q16", "%", 16)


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
        "g", "tr", "psi_q24", "psi_dot_q16", "theta_q16", "theta_lpf_q16", "theta_dot_q16",
        "r_dot_q28", "theta_ref_q32", "e_q32", "u_q16",
    )

    def __init__(self, gains: FixedGains, tracker: RangeTracker) -> None:
        self.g = gains
        self.tr = tracker
        declare_core_variables(tracker)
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
        tr = self.tr
        mn = tr.mn
        mx = tr.mx
        track = tr.track

        # r_dot[k] = r_dot[k-1] + (1 - A_R) (cmd/100 K_THETADOT - r_dot[k-1])          (Q28 rad/s)
        r = self.r_dot_q28
        r += ((cmd_forward * g.rdot_per_cmd_q28 - r) * g.one_minus_ar_q30 + (1 << 29)) >> 30
        if not mn[6] <= r <= mx[6]:
            r = track(6, r)

        # theta[k] = DEG2RAD (l + r) / 2 + psi[k-1]                                     (Q16 rad)
        psi = self.psi_q24
        psi16 = (psi + (1 << 7)) >> 8
        th = (((motor_l_deg + motor_r_deg) * g.deg2rad_q30 + (1 << 14)) >> 15) + psi16
        if not mn[3] <= th <= mx[3]:
            th = track(3, th)

        # theta_dot = (lpf[k] - lpf[k-1]) / dt = (1 - A_D) / dt (theta[k] - lpf[k-1])     (Q16 rad/s)
        lpf = self.theta_lpf_q16
        d = th - lpf
        thd = (d * g.thetadot_gain_q20 + (1 << 19)) >> 20
        if not mn[5] <= thd <= mx[5]:
            thd = track(5, thd)
        lpf += (d * g.one_minus_ad_q30 + (1 << 29)) >> 30
        if not mn[4] <= lpf <= mx[4]:
            lpf = track(4, lpf)

        # psi_dot[k] = DEG2RAD (gyro - offset)                                          (Q16 rad/s)
        rate = (gyro << 20) - offset_q20
        if not mn[0] <= rate <= mx[0]:
            rate = track(0, rate)
        psid = (rate * g.deg2rad_q30 + (1 << 33)) >> 34
        if not mn[2] <= psid <= mx[2]:
            psid = track(2, psid)

        # theta_ref[k-1] - theta[k] and e[k-1] in Q16 for the feedback
        tref = self.theta_ref_q32
        terr = ((tref + (1 << 15)) >> 16) - th
        if not mn[8] <= terr <= mx[8]:
            terr = track(8, terr)
        e = self.e_q32
        e16 = (e + (1 << 15)) >> 16
        if not mn[10] <= e16 <= mx[10]:
            e16 = track(10, e16)

        # voltage demand: K_I e + K_F (ref - x)                                          (Q32 V)
        acc = (
            g.ki_q16 * e16
            + g.kf0_q16 * terr
            - g.kf1_q16 * psi16
            + g.kf2_q16 * (((r + (1 << 11)) >> 12) - thd)
            - g.kf3_q16 * psid
        )
        if not mn[11] <= acc <= mx[11]:
            acc = track(11, acc)

        # u = demand / Vmax x 100: rounded to nearest, halves away from zero              (Q16 %)
        n = acc * 100
        half = vmax_q16 >> 1
        u = (n + half) // vmax_q16 if n >= 0 else -((half - n) // vmax_q16)
        if not mn[12] <= u <= mx[12]:
            u = track(12, u)

        turn = cmd_turn * g.turn_per_cmd_q16
        pl = u + turn
        pr = u - turn
        if pl > PWM_MAX_Q16:
            pl = PWM_MAX_Q16
        elif pl < -PWM_MAX_Q16:
            pl = -PWM_MAX_Q16
        if pr > PWM_MAX_Q16:
            pr = PWM_MAX_Q16
        elif pr < -PWM_MAX_Q16:
            pr = -PWM_MAX_Q16
        pwm_l = pl >> 16 if pl >= 0 else -((-pl) >> 16)
        pwm_r = pr >> 16 if pr >= 0 else -((-pr) >> 16)

        # state updates: e[k] = e[k-1] + dt terr; theta_ref[k] = theta_ref[k-1] + dt r_dot[k]; psi[k] = psi[k-1] + dt psi_dot[k]
        e += (terr * g.dt_q36 + (1 << 19)) >> 20
        if not mn[9] <= e <= mx[9]:
            e = track(9, e)
        tref += (r * g.dt_q34 + (1 << 29)) >> 30
        if not mn[7] <= tref <= mx[7]:
            tref = track(7, tref)
        psi += (rate * g.psi_per_count_tick_q36 + (1 << 31)) >> 32
        if not mn[1] <= psi <= mx[1]:
            psi = track(1, psi)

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
