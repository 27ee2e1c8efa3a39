"""mzdpd.dpd"""
