//! The simulated battery: drains with the power the rotors draw.
//!
//! Open-circuit voltage is linear in the state of charge between BAT1_V_EMPTY and
//! BAT1_V_CHARGED per cell, the model PX4's voltage-based estimate assumes
//! (PX4-Autopilot `src/lib/battery/battery.cpp`, `calculateStateOfChargeVoltageBased`).
//! The pack sags by I * R under load. Like PX4 SITL's battery (`SIM_BAT_MIN_PCT`), the charge
//! never drops below a floor so that long simulations do not end in low-battery failsafes
//! unless asked to.

/// Electrical-to-shaft efficiency of motor + ESC. An assumed typical value for small
/// brushless drives (0.7-0.8 is the usual range); no datasheet backs the simulated motors.
pub const DRIVE_EFFICIENCY: f64 = 0.75;
/// Power of the avionics (flight controller, GPS, radio) in W: an assumed typical figure.
pub const AVIONICS_POWER_W: f64 = 3.0;
/// Internal resistance per cell (ohm): an assumed typical LiPo figure (5-20 mOhm per cell).
pub const CELL_RESISTANCE_OHM: f64 = 0.01;

/// What BATTERY_STATUS and SYS_STATUS report.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BatteryReading {
    pub voltage_v: f64,
    pub current_a: f64,
    /// Remaining charge in [0, 1].
    pub remaining: f64,
    pub consumed_mah: f64,
    pub consumed_wh: f64,
}

/// A LiPo pack.
#[derive(Debug, Clone)]
pub struct Battery {
    pub cells: u32,
    pub capacity_mah: f64,
    pub v_charged: f64,
    pub v_empty: f64,
    /// Floor of the state of charge in [0, 1] (SIM_BAT_MIN_PCT / 100).
    pub min_remaining: f64,
    consumed_mah: f64,
    consumed_wh: f64,
    last: BatteryReading,
}

impl Battery {
    pub fn new(cells: u32, capacity_mah: f64, v_charged: f64, v_empty: f64) -> Self {
        let cells = cells.max(1);
        let mut b = Battery {
            cells,
            capacity_mah: capacity_mah.max(1.0),
            v_charged,
            v_empty,
            min_remaining: 0.0,
            consumed_mah: 0.0,
            consumed_wh: 0.0,
            last: BatteryReading {
                voltage_v: 0.0,
                current_a: 0.0,
                remaining: 1.0,
                consumed_mah: 0.0,
                consumed_wh: 0.0,
            },
        };
        b.last = b.reading(0.0);
        b
    }

    fn remaining(&self) -> f64 {
        (1.0 - self.consumed_mah / self.capacity_mah).clamp(self.min_remaining.clamp(0.0, 1.0), 1.0)
    }

    fn reading(&self, current_a: f64) -> BatteryReading {
        let soc = self.remaining();
        let ocv = f64::from(self.cells) * (self.v_empty + (self.v_charged - self.v_empty) * soc);
        let r = f64::from(self.cells) * CELL_RESISTANCE_OHM;
        BatteryReading {
            voltage_v: (ocv - current_a * r).max(0.0),
            current_a,
            remaining: soc,
            consumed_mah: self.consumed_mah,
            consumed_wh: self.consumed_wh,
        }
    }

    /// Draws `shaft_power_w` (sum of rotor torque x speed) for `dt_s`.
    pub fn update(&mut self, shaft_power_w: f64, dt_s: f64) -> BatteryReading {
        let p = shaft_power_w.max(0.0) / DRIVE_EFFICIENCY + AVIONICS_POWER_W;
        let v = self
            .last
            .voltage_v
            .max(f64::from(self.cells) * self.v_empty * 0.5);
        let i = p / v;
        if self.remaining() > self.min_remaining {
            self.consumed_mah += i * dt_s / 3.6; // A*s -> mAh: 1 mAh = 3.6 A s
            self.consumed_wh += p * dt_s / 3600.0;
        }
        self.last = self.reading(i);
        self.last
    }

    pub fn last(&self) -> BatteryReading {
        self.last
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_pack_voltage_and_drain_law() {
        let mut b = Battery::new(4, 5000.0, 4.05, 3.6);
        assert!((b.last().voltage_v - 16.2).abs() < 1e-9);
        // One minute at 238 W of shaft power: energy is exactly P t; charge is P t / V with
        // V between the sagging and the open-circuit voltage.
        let mut r = b.last();
        for _ in 0..60_000 {
            r = b.update(238.0, 0.001);
        }
        let p = 238.0 / DRIVE_EFFICIENCY + AVIONICS_POWER_W;
        assert!((r.consumed_wh - p * 60.0 / 3600.0).abs() < 1e-6, "{r:?}");
        let (lo, hi) = (p / 16.2 * 60.0 / 3.6, p / r.voltage_v * 60.0 / 3.6);
        assert!(
            r.consumed_mah > lo && r.consumed_mah < hi,
            "{lo} {hi} {r:?}"
        );
        assert!(r.remaining < 1.0 && r.voltage_v < 16.2);
    }

    #[test]
    fn floor_holds() {
        let mut b = Battery::new(1, 10.0, 4.2, 3.5);
        b.min_remaining = 0.5;
        for _ in 0..100_000 {
            b.update(50.0, 0.01);
        }
        assert!((b.last().remaining - 0.5).abs() < 1e-9);
    }
}
