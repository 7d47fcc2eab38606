"""The camera service: edge aggregation of heterogeneous cameras into synchronised, timestamped frame sets."""
