"""The lab: the fleet as real ``comanip`` processes, for tests and benchmarks.

* :mod:`lab.loopback`: processes on one Zenoh router on 127.0.0.1, and an observer of what
  they publish (the integration and end-to-end tests, the benches);
* :mod:`lab.netns`: a private network of Linux namespaces, one per host, with links that can
  be cut or impaired (:mod:`lab.link_emulator` where the kernel has no ``sch_netem``);
* :mod:`lab.faults`: the fleet across those namespaces, watched by :mod:`lab.probe`, and the
  fault scenarios injected into it (the fault tests, ``comanip bench faults``).
"""
