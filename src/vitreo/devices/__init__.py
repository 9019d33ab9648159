"""Device interfaces (``typing.Protocol``) that simulated and real drivers both implement."""
