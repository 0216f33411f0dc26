//! The dynamics of one physics step: the person's walk, the environment's force on the tool,
//! RK4 on (q, q̇) with the joint torques held, and the holding brakes.

use nalgebra::Vector3;

use crate::joints::MAX_JOINTS;

use super::{BRAKE_DECEL_RAD_S2, HUMAN_SPEED_M_S, InjectedFault, SimDriveState, SimRobot};

impl SimRobot {
    /// One physics step ending at `t` (`rel`: ns since the start).
    pub(super) fn physics(&mut self, t: u64, rel: u64) {
        // Drives: MIT law on the state at the start of the step, watchdog.
        self.update_drives(t);
        let dt = self.dt_ns as f64 * 1e-9;
        self.walk_person(rel, dt);
        let tau = self.joint_torques(rel);
        self.tau_total = tau;
        self.integrate(&tau, dt);
    }

    /// The person walks at [`HUMAN_SPEED_M_S`] towards where the `human` faults want them
    /// (or the far distance): to be at DIST_M when a fault starts, they set off that long
    /// before it (at the simulation's start at the latest, then arriving later), stay while it
    /// lasts and walk away after. The approach speed is the walk's, positive toward the robot.
    fn walk_person(&mut self, rel: u64, dt: f64) {
        let target = self
            .faults
            .iter()
            .filter(|f| {
                f.duration_ns
                    .is_none_or(|d| rel < f.start_ns.saturating_add(d))
            })
            .filter_map(|f| match f.kind {
                InjectedFault::Human { distance_m } => {
                    let ahead_s = f.start_ns.saturating_sub(rel) as f64 * 1e-9;
                    Some(distance_m + HUMAN_SPEED_M_S * ahead_s)
                }
                _ => None,
            })
            .fold(self.far_m, f64::min);
        let step = HUMAN_SPEED_M_S * dt;
        let before = self.human_m;
        self.human_m += (target - self.human_m).clamp(-step, step);
        self.human_speed = if dt > 0.0 {
            (before - self.human_m) / dt
        } else {
            0.0
        };
    }

    /// The total joint torques of the step: the drives', plus the environment's force on the
    /// tool (contact faults and the wall, kept in `f_ext`) through the Jacobian transpose.
    fn joint_torques(&mut self, rel: u64) -> [f64; MAX_JOINTS] {
        let n = self.n;
        let push: f64 = self
            .faults
            .iter()
            .filter(|f| f.active(rel))
            .filter_map(|f| match f.kind {
                InjectedFault::Contact { force_n } => Some(force_n),
                _ => None,
            })
            .sum();
        // The hands of `push` faults, base frame.
        let hand: Vector3<f64> = self
            .faults
            .iter()
            .filter(|f| f.active(rel))
            .filter_map(|f| match f.kind {
                InjectedFault::Push { force_n } => Some(Vector3::from(force_n)),
                _ => None,
            })
            .sum();
        let mut tau = [0.0; MAX_JOINTS];
        for j in 0..n {
            tau[j] = self.drives[j].tau_nm;
        }
        self.f_ext = Vector3::zeros();
        if push != 0.0 || hand != Vector3::zeros() || self.wall.is_some() {
            self.add_contact(Vector3::new(-push, 0.0, 0.0) + hand, &mut tau);
        }
        tau
    }

    /// Adds the pushes (`push`, base frame) and the wall's spring force to `tau`.
    fn add_contact(&mut self, push: Vector3<f64>, tau: &mut [f64; MAX_JOINTS]) {
        let n = self.n;
        let q = &self.q[..n];
        if let (Ok(tool), Ok(())) = (
            self.model.forward_kinematics(q),
            self.model.jacobian(q, &mut self.jac),
        ) {
            let mut f = push;
            if let Some(w) = &self.wall {
                let p = tool.translation.vector;
                let depth = -(p - w.point_m).dot(&w.normal);
                if depth > 0.0 {
                    let mut v = Vector3::zeros();
                    for j in 0..n {
                        for r in 0..3 {
                            v[r] += self.jac[(r, j)] * self.qd[j];
                        }
                    }
                    let fn_ =
                        (w.stiffness_n_m * depth - w.damping_n_s_m * v.dot(&w.normal)).max(0.0);
                    f += w.normal.into_inner() * fn_;
                }
            }
            if f.iter().all(|x| x.is_finite()) {
                self.f_ext = f;
                for j in 0..n {
                    tau[j] += (0..3).map(|r| self.jac[(r, j)] * f[r]).sum::<f64>();
                }
            }
        }
    }

    /// RK4 on (q, q̇) over `dt` with `tau` held, then the brakes; when the model fails or the
    /// result is not finite, the position is held and the velocity zeroed.
    fn integrate(&mut self, tau: &[f64; MAX_JOINTS], dt: f64) {
        let n = self.n;
        let (q0, v0) = (self.q, self.qd);
        let mut k_q = [[0.0; MAX_JOINTS]; 4];
        let mut k_v = [[0.0; MAX_JOINTS]; 4];
        let mut ok = true;
        for s in 0..4 {
            let h = match s {
                0 => 0.0,
                1 | 2 => 0.5 * dt,
                _ => dt,
            };
            let mut qs = [0.0; MAX_JOINTS];
            let mut vs = [0.0; MAX_JOINTS];
            for j in 0..n {
                let (pq, pv) = if s == 0 {
                    (0.0, 0.0)
                } else {
                    (k_q[s - 1][j], k_v[s - 1][j])
                };
                qs[j] = q0[j] + h * pq;
                vs[j] = v0[j] + h * pv;
            }
            k_q[s] = vs;
            if self
                .model
                .forward_dynamics(&qs[..n], &vs[..n], &tau[..n], &mut k_v[s][..n])
                .is_err()
            {
                ok = false;
                break;
            }
        }
        self.stats.steps += 1;
        if ok {
            let mut nq = q0;
            let mut nv = v0;
            for j in 0..n {
                nq[j] += dt / 6.0 * (k_q[0][j] + 2.0 * k_q[1][j] + 2.0 * k_q[2][j] + k_q[3][j]);
                nv[j] += dt / 6.0 * (k_v[0][j] + 2.0 * k_v[1][j] + 2.0 * k_v[2][j] + k_v[3][j]);
            }
            if nq[..n].iter().chain(&nv[..n]).all(|x| x.is_finite()) {
                self.apply_brakes(&q0, &v0, &mut nq, &mut nv, dt);
                self.q = nq;
                self.qd = nv;
                return;
            }
        }
        self.stats.model_errors += 1;
        self.qd = [0.0; MAX_JOINTS];
    }

    /// The holding brakes: every joint whose drive is not enabled is braked, decelerating at
    /// [`BRAKE_DECEL_RAD_S2`] to standstill and held there, as a robot's spring-applied brakes
    /// do when power is off (safe brake control; without brakes a disabled arm would fall).
    /// The braked joint's motion replaces the free motion the integrator gave it.
    fn apply_brakes(
        &self,
        q0: &[f64; MAX_JOINTS],
        v0: &[f64; MAX_JOINTS],
        nq: &mut [f64; MAX_JOINTS],
        nv: &mut [f64; MAX_JOINTS],
        dt: f64,
    ) {
        for j in 0..self.n {
            if self.drives[j].state == SimDriveState::Enabled {
                continue;
            }
            let v = v0[j];
            let slowed = v.signum() * (v.abs() - BRAKE_DECEL_RAD_S2 * dt).max(0.0);
            nv[j] = slowed;
            nq[j] = q0[j] + 0.5 * (v + slowed) * dt;
        }
    }
}
