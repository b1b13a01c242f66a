//! Vehicle physics: presets, dynamics models, mixer, motors, RK4, batched step, sensors.
