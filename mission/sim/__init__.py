"""The simulated side: a simulated VDA 5050 robot (``robot``) and its readings (``readings``),
soaks of the precedence (``soak``), and the fuzzing of every surface (``fuzzing``).

Above the service and the views (it drives them as a robot or an attacker would), below the CLI.
Nothing in the mission imports it but the CLI.
"""
