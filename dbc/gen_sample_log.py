#!/usr/bin/env python3
"""Writes dbc/robot-sample.log: 200 ms of the reference robot's traffic in candump -l format.

Run: python3 dbc/gen_sample_log.py > dbc/robot-sample.log   (needs: pip install cantools)
The two-link arm swings slowly; encoder, torque, IMU, F/T, E-stop and distance frames carry
alive counters and CRC-8 SAE J1850 over the data ID (low byte of the CAN ID) and bytes 0-6.
"""
import math
import cantools

db = cantools.database.load_file("dbc/robot.dbc")


def crc8(data_id, payload):
    crc = 0xFF
    for b in [data_id & 0xFF] + list(payload[:7]):
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def frame(name, values, crc_signal=None):
    m = db.get_message_by_name(name)
    if crc_signal:
        values[crc_signal] = 0
        data = bytearray(m.encode(values))
        values[crc_signal] = crc8(m.frame_id, data)
    data = m.encode(values)
    fid = f"{m.frame_id:08X}" if m.is_extended_frame else f"{m.frame_id:03X}"
    return f"{fid}#{data.hex().upper()}"


t0 = 1765600000.0
lines = []
for k in range(200):  # 1 ms steps
    t = t0 + k * 1e-3
    stamp = f"({t:.6f}) can0 "
    q = [0.3 * math.sin(2 * math.pi * 0.5 * k * 1e-3), 0.2 * math.sin(2 * math.pi * 0.7 * k * 1e-3)]
    for j in (1, 2):
        lines.append(stamp + frame(f"DriveCmd_J{j}", {f"PosCmd_J{j}": q[j - 1], f"VelCmd_J{j}": 0, f"Kp_J{j}": 0,
                                                      f"Kd_J{j}": 0, f"TorqueFf_J{j}": 5.0 * j}))
        counts = int(q[j - 1] * 50 * 16384 / (2 * math.pi)) & 0xFFFFFFFF
        lines.append(stamp + frame(f"Encoder_J{j}", {f"Counts_J{j}": counts, f"EncStatus_J{j}": 0,
                                                     f"EncAlive_J{j}": k % 16}, f"EncCrc_J{j}"))
    if k % 10 == 0:
        n = k // 10
        for j in (1, 2):
            lines.append(stamp + frame(f"JointTorque_J{j}", {f"Torque_J{j}": 5.0 * j, f"TqAlive_J{j}": n % 16}, f"TqCrc_J{j}"))
        lines.append(stamp + frame("ImuAccel", {"AccX": 0.1, "AccY": 9.81, "AccZ": 0.0, "AccAlive": n % 256}, "AccCrc"))
        lines.append(stamp + frame("ImuGyro", {"GyroX": 0.0, "GyroY": 0.0, "GyroZ": 0.05, "GyroAlive": n % 256}, "GyroCrc"))
        lines.append(stamp + frame("FtForce", {"FtSample": n % 256, "Fx": 0.5, "Fy": -1.0, "Fz": 2.0, "FtStatus": 0}))
        lines.append(stamp + frame("FtTorque", {"FtSampleT": n % 256, "Tx": 0.01, "Ty": 0.0, "Tz": -0.02, "FtStatusT": 0}))
        lines.append(stamp + frame("EStop", {"Pressed": 0, "PressedInv": 1, "AliveCounter": n % 16}, "Crc"))
    if k % 20 == 0:
        for j in (1, 2):
            lines.append(stamp + frame(f"DriveStatus_J{j}", {f"State_J{j}": 1, f"Fault_J{j}": 0, f"Pos_J{j}": q[j - 1],
                                                            f"Vel_J{j}": 0, f"Current_J{j}": 2.5 * j, f"Temp_J{j}": 35}))
        lines.append(stamp + frame("HumanDistance", {"Distance": 2.5, "ApproachSpeed": 0.0, "DistValid": 1,
                                                      "DistAlive": (k // 20) % 16}, "DistCrc"))
    if k % 100 == 0:
        for node in ("GATEWAY", "DRIVE1", "DRIVE2"):
            lines.append(stamp + frame(f"Heartbeat_{node}", {f"NmtState_{node}": 5, f"HbCounter_{node}": k // 100}))
print("\n".join(lines))
