"""The netsusp nodes: separate processes on a CAN bus, each a thin adapter over netsusp_core.

* :mod:`nodes.plant`      actuator/plant, time master, buffer 2
* :mod:`nodes.sensor`     samples PLANT_TRUTH, sends SENSOR_STATE and ROAD
* :mod:`nodes.controller` buffer 1 and the control law
* :mod:`nodes.injector`   drops, delays, corrupts, duplicates frames between them
* :mod:`nodes.launch`     starts all four on a bus (``make run``)
"""
