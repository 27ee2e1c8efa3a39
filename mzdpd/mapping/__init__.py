"""mzdpd.mapping"""
