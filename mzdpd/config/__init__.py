"""mzdpd.config"""
