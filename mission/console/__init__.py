"""The operator's console: a web page for the people who run the patrols (``patrol console``).

One more client of a site's service, on the same Zenoh keys and queryables as the CLI, never a
second path to the state. Its pure core: ``access`` (the roles and what each may do, the
requests a page makes turned into the service's), ``sessions`` (logins, their cookies and CSRF
tokens, failed logins slowed), ``users`` (the users file, argon2id hashes), ``picture`` (a map
drawn at screen resolution) and ``answers`` (what a site's service tells a console). Its
adapters: ``endpoint`` (the service's side: the ``patrol/{site}/console`` queryable), ``link``
(the console's side of Zenoh: robots' states, questions to the services) and ``app`` (the
Starlette application under uvicorn, with the page in ``static/``).

It may import every wing below it (service, sites, results, audit, site, views) and
``transport``; nothing imports it but the CLI.
"""
