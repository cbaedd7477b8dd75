"""Network faults on real links: the fault-injecting relay (:mod:`net.relay`) and the
namespaces the tests build (:mod:`net.netns`)."""
