# modrobot_can_bridge parameters: exactly the node's defaults (test_config_files.py checks it).
# Use with: modrobot_can_bridge --ros-args --params-file config/can_bridge.yaml
modrobot_can_bridge:
  ros__parameters:
    can_interface: socketcan      # python-can interface (virtual: one process only)
    can_channel: can0             # python-can channel
    can_bitrate: 1000000          # bit rate, bit/s
    rate_hz: 1000.0               # SYNC rate, Hz (5 modules at 1 kHz: 95 % of 1 Mbit/s; 500 on hardware)
    lockstep: true                # SYNC waits for the previous feedback and (if commanded) its answer
    lockstep_timeout_ms: 20.0     # longest wait of a SYNC past its due time, ms
    command_timeout_ms: 50.0      # lockstep waits for answers only within this of the last command, ms
    rt_priority: 50               # SCHED_FIFO priority of the SYNC cycle, 0: normal scheduling (docs/realtime.md)
    lock_memory: true             # mlockall when rt_priority > 0
