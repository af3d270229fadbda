"""The nao-home simulator: a MuJoCo home built from a scenario, NAO-sized robots, their
sensors (sonar, IMU, odometry, head camera) and the lockstep clock over Zenoh.

Pure parts: ``textures`` (numpy images), ``world`` (MjSpec builder), ``sensors`` (noise
models), ``engine`` (physics + sensor synthesis, no Zenoh). Wiring: ``service``.
"""
