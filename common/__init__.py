"""What every side of rlsteer uses: declarative configuration fields, real-time scheduling and a
node's run tail. Neither a link (`bridge`) nor a PC (`simulator_pc`, `system_pc`)."""
