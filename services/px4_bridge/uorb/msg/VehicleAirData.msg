# From PX4/PX4-Autopilot msg/VehicleAirData.msg @ 2b8d072b8f78d8c7206df02213ca887c7ac05ba7; BSD-3-Clause, Copyright (c) PX4 Development Team.
# NOT VERIFIED: this build does not publish vehicle_air_data over Zenoh, so no hash to check against.

# Vehicle air data

uint64 timestamp # [us] Time since system start
uint64 timestamp_sample # [us] Timestamp of the raw data
uint32 baro_device_id # Unique device ID for the selected barometer
float32 baro_alt_meter # [m] [@frame MSL] Altitude above MSL calculated from temperature compensated baro sensor data using an ISA corrected for sea level pressure SENS_BARO_QNH.
float32 baro_pressure_pa # [Pa] Absolute pressure
float32 ambient_temperature # [degC] Ambient temperature
uint8 temperature_source # Source of temperature data: 0: Default Temperature (15°C), 1: External Baro, 2: Airspeed
float32 rho # [] Air density
uint8 calibration_count # Calibration changed counter. Monotonically increases whenever calibration changes.
