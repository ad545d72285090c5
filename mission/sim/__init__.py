"""The simulated side: a simulated VDA 5050 robot (``robot``, its ``motion``) and its readings
(``readings``), soaks of the precedence (``soak``), and the fuzzing of every surface: hostile
documents (``mutations``), the link's entry points (``fuzzing``), and issue 34's campaign
(``fuzz_campaign``, the tally, on the ``fuzz_stand``, driving the site service's surfaces
``fuzz_service`` and the control room's ``fuzz_fleet``; hostile site files ``fuzz_files``).

Above the service and the views (it drives them as a robot or an attacker would), below the CLI.
Nothing in the mission imports it but the CLI.
"""
