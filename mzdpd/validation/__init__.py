"""mzdpd.validation"""
