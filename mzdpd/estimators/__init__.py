"""mzdpd.estimators"""
