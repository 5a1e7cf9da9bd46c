"""Plant physics of the steer-by-wire bench: vehicle, tire, road, steering, rack, sensors, driver.

Pure Python with no FMI inside; the FMUs in ``fmu_src`` translate between FMI variables
and these functions.
"""
