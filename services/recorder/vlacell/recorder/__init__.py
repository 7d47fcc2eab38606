"""The recorder service: every bus message of a cell into one MCAP file per episode; replay, recovery, export."""
