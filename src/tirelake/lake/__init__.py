"""The Parquet lake: its tables and partitions, atomic parts, scans, the DuckDB catalog and `verify`."""
