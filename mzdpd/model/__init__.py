"""mzdpd.model"""
