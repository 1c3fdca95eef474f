"""The rig's world: its export formats (TDMS, Flat-Trac .dat, campaign.yaml, test_plan.csv)
and the simulator that writes them."""
