"""What several test files share: the checkout's paths (:mod:`.paths`), the
paper's figures (:mod:`.figures`), waiting for a condition (:mod:`.wait`)
and the fault-injecting TCP proxy (:mod:`.faultproxy`).  Test files import
from here, never from one another."""
