"""Test and benchmark tooling for the HIL links (process harness, fault injectors, CAN relay); not shipped with nxtway."""
