"""mzdpd.io"""
